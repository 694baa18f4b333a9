"""``rad2 ingest``: logs -> versioned clip datasets."""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(help="Turn driving logs into a versioned clip dataset (each ingest is a run).", no_args_is_help=True)


def _progress(total: int | None, label: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from rad2cli.cli.common import console

    p = Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                 console=console(stderr=True), transient=True)
    return p, p.add_task(label, total=total)


def _done(ds, run_id: str) -> None:
    from rad2cli.cli.common import console

    console().print(f"dataset [bold]{ds.ref}[/]: {len(ds)} clips at {ds.path}  (run {run_id})")


@app.command("synthetic")
def synthetic(
    clips: int = typer.Option(512, "--clips", help="Number of clips to generate."),
    seed: int = typer.Option(0, "--seed", help="Random seed (clip i depends only on seed and i)."),
    name: str = typer.Option("demo", "--name", help="Dataset name."),
    workers: int = typer.Option(2, "--workers", help="Generator processes."),
):
    """Procedural roads, IDM/MOBIL traffic and safety/efficiency scenario families (no download)."""
    from rad2cli.ingest import ingest_synthetic

    prog, task = _progress(clips, "generating")
    with prog:
        ds, run_id = ingest_synthetic(name, clips, seed, workers=workers, on_clip=lambda c: prog.advance(task))
    _done(ds, run_id)


def _real(source: str):
    def cmd(
        path: Path = typer.Argument(..., help="A file or a folder of files."),
        name: str = typer.Option(..., "--name", help="Dataset name."),
    ):
        from rad2cli.ingest import ingest_path

        prog, task = _progress(None, f"reading {source}")
        with prog:
            ds, run_id = ingest_path(source, path, name, on_clip=lambda c: prog.advance(task))
        _done(ds, run_id)

    return cmd


app.command("av2", help="Argoverse 2 motion-forecasting scenarios (parquet + map JSON); ego = track AV.")(_real("av2"))
app.command("womd", help="Waymo Open Motion Scenario TFRecords (decoded without TensorFlow).")(_real("womd"))
app.command("scenarionet", help="ScenarioNet pickles (nuScenes, nuPlan, Waymo, AV2 converters), restricted unpickler.")(_real("scenarionet"))
