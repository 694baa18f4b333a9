"""``rad2 datasets ls | show | merge``."""

from __future__ import annotations

from typing import List

import typer

app = typer.Typer(help="List clip datasets and show one's contents and lineage.", no_args_is_help=True)


@app.command("ls")
def ls():
    """All dataset versions, oldest first."""
    from rich.table import Table

    from rad2cli.cli.common import console
    from rad2cli.data.store import list_datasets

    t = Table("name", "version", "clips", "source", "created", "run")
    for ds in list_datasets():
        m = ds.manifest
        t.add_row(m["name"], m["version"], str(m["row_counts"]["clips"]), m["source"]["name"], m["created"], str(m.get("run_id")))
    console().print(t)


@app.command("show")
def show(
    ref: str = typer.Argument(..., help="NAME, NAME@VERSION or NAME@VERSION:SUBSET."),
    clips: bool = typer.Option(False, "--clips", help="Also print one row per clip."),
):
    """Counts, scenario mix, durations and lineage of a dataset version."""
    from rich.table import Table

    from rad2cli.cli.common import console
    from rad2cli.data.store import open_dataset
    from rad2cli.data.summary import clip_summaries

    ds = open_dataset(ref)
    m = ds.manifest
    con = console()
    con.print(f"[bold]{ds.ref}[/]  {ds.path}")
    con.print(f"source: {m['source']['name']} {m['source'].get('params', {})}")
    con.print(f"created {m['created']} by run {m.get('run_id')}; parents {m.get('parents') or '-'}")
    rc = m["row_counts"]
    signals = f"{rc['signals']} traffic signals" if "signals" in rc else "no traffic signals recorded"
    con.print(f"rows: {rc['clips']} clips, {rc['tracks']} track-steps, {rc['map']} map elements; {signals}")
    df = ds.clips_table
    dur = (df["num_steps"] - 1) * df["dt"]
    con.print(f"duration: min {dur.min():.1f} s, mean {dur.mean():.1f} s, max {dur.max():.1f} s, total {dur.sum() / 3600:.2f} h")
    mix = Table("scenario", "clips", "share")
    counts = df["scenario"].value_counts()
    for sc, n in counts.items():
        mix.add_row(str(sc), str(n), f"{n / len(df):.1%}")
    con.print(mix)
    subs = ds.subsets
    if subs:
        st = Table("subset", "clips", "address")
        for k, v in subs.items():
            st.add_row(k, str(len(v)), f"{ds.version_ref}:{k}")
        con.print(st)
    if clips:
        t = Table("clip_id", "scenario", "duration s", "tracks", "map elements", "ego distance m", "ego max speed m/s")
        for s in clip_summaries(ds):
            t.add_row(s["clip_id"], s["scenario"], f"{s['duration_s']:.1f}", str(s["tracks"]), str(s["map_elements"]),
                      f"{s['ego_distance_m']:.1f}", f"{s['ego_max_speed_mps']:.1f}")
        con.print(t)


def merge(
    refs: List[str] = typer.Argument(..., metavar="A B ...", help="Two or more datasets: NAME[@VERSION][:SUBSET]."),
    name: str = typer.Option(..., "--name", help="Name of the merged dataset."),
):
    """Merge datasets into a new version (rows copied; colliding clip ids become PARENT/ID).

    The manifest names every parent version; subsets are carried over."""
    import sys

    from rad2cli.cli.common import console
    from rad2cli.cli.progress import progress, progress_events
    from rad2cli.recipes.ingest import merge_datasets

    with progress("merging") as prog:
        ds, run_id = merge_datasets(list(refs), name, argv=sys.argv, on_event=progress_events(prog))
    renamed = ds.manifest.get("merge", {}).get("renamed_clips", 0)
    console().print(f"dataset [bold]{ds.ref}[/]: {len(ds)} clips from {len(ds.manifest['parents'])} parents "
                    f"({renamed} clip ids namespaced) at {ds.path}  (run {run_id})")


app.command("merge")(merge)


@app.command("verify")
def verify(
    ref: str = typer.Argument(None, help="NAME (all its versions) or NAME@VERSION; all datasets when left out."),
    deep: bool = typer.Option(False, "--deep", help="Decode and rehash every table, also where its bytes match."),
):
    """Recompute each version's checksums file by file: intact, modified or unreadable (exit 2 on any mismatch)."""
    from rich.table import Table

    from rad2cli.cli.common import console
    from rad2cli.data.verify import verify_datasets
    from rad2cli.errors import Rad2InputError

    checks = verify_datasets(ref, deep=deep)
    style = {"intact": "green", "modified": "red", "unreadable": "red"}
    t = Table("dataset", "file", "status", "detail", "s")
    for c in checks:
        t.add_row(c.dataset, c.file, f"[{style[c.status]}]{c.status}[/]", c.detail, f"{c.seconds:.2f}")
    console().print(t)
    bad = [c for c in checks if c.status != "intact"]
    versions = len({c.dataset for c in checks})
    if bad:
        first = bad[0]
        raise Rad2InputError(f"{len(bad)} of {len(checks)} files in {versions} version(s) failed verification; first: "
                             f"{first.status} ({first.detail})", file=f"{first.dataset}/{first.file}")
    console().print(f"{len(checks)} files in {versions} version(s) intact")
