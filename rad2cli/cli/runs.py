"""``rad2 runs ls | show``."""

from __future__ import annotations

from typing import Optional

import typer

app = typer.Typer(help="List and inspect runs.", no_args_is_help=True)


@app.command("ls")
def ls(
    command: Optional[str] = typer.Option(None, "--command", help="Only runs of this command (e.g. 'ingest', 'pretrain')."),
    status: Optional[str] = typer.Option(None, "--status", help="running, finished, failed, interrupted or killed."),
):
    """Runs, oldest first."""
    from rich.table import Table

    from rad2cli.cli.common import console
    from rad2cli.errors import Rad2InputError
    from rad2cli.tracking.runs import STATUSES, list_runs

    if status is not None and status not in STATUSES:
        raise Rad2InputError(f"unknown status {status!r}; expected one of {STATUSES}", field="status")
    t = Table("id", "command", "status", "start", "end")
    for i in list_runs(command=command, status=status):
        t.add_row(i["id"], str(i.get("command")), i.get("status", "?"), str(i.get("start")), str(i.get("end") or "-"))
    console().print(t)


@app.command("show")
def show(run_id: str = typer.Argument(..., help="Run id (or a unique prefix).")):
    """A run's record: command, status, config, lineage, metrics and artifacts."""
    import json
    from pathlib import Path

    from rad2cli.cli.common import console
    from rad2cli.tracking.runs import find_run, read_metrics

    info = find_run(run_id)
    con = console()
    path = Path(info["path"])
    con.print(f"[bold]{info['id']}[/]  {path}")
    for k in ("command", "status", "start", "end", "seed", "error"):
        if info.get(k) is not None:
            con.print(f"{k}: {info[k]}")
    con.print(f"argv: {' '.join(info.get('argv') or [])}")
    g = info.get("git") or {}
    con.print(f"git: {g.get('commit')} {'(dirty)' if g.get('dirty') else ''}")
    con.print(f"parents: {json.dumps(info.get('parents'))}")
    if info.get("outputs"):
        con.print(f"outputs: {json.dumps(info['outputs'])}")
    con.print(f"config: {json.dumps(info.get('config'), default=str)}")
    con.print("packages: " + ", ".join(f"{k} {v}" for k, v in (info.get("packages") or {}).items() if v))
    m = read_metrics(path)
    if len(m):
        last = m.sort_values("step").groupby("name").tail(1)
        con.print("metrics (last value): " + ", ".join(f"{r.name}={r.value:.4g} @ {r.step}" for r in last.itertuples()))
    rrd = path / "recording.rrd"
    if rrd.exists():
        try:
            from rad2cli.viz.inspect import is_truncated

            note = "TRUNCATED (the run was cut short)" if is_truncated(rrd) else "complete"
        except ImportError:
            note = "present"
        con.print(f"recording: {rrd} ({note})")
    arts = sorted(p.relative_to(path).as_posix() for p in path.rglob("*") if p.is_file())
    con.print("files: " + ", ".join(arts))
