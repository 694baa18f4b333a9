"""``rad2 ingest``: logs -> versioned clip datasets."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

app = typer.Typer(help="Turn driving logs into a versioned clip dataset (each ingest is a run).",
                  short_help="Turn driving logs into a versioned clip dataset.", no_args_is_help=True)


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
    from rad2cli.recipes.ingest import ingest_synthetic

    from rad2cli.cli.progress import progress, progress_events

    with progress("generating") as prog:
        ds, run_id = ingest_synthetic(name, clips, seed, workers=workers, on_event=progress_events(prog))
    _done(ds, run_id)


def _ingest(source: str, path: Path, name: str, **kwargs) -> None:
    from rad2cli.recipes.ingest import ingest_path

    from rad2cli.cli.progress import progress, progress_events

    with progress(f"reading {source}") as prog:
        ds, run_id = ingest_path(source, path, name, on_event=progress_events(prog), **kwargs)
    _done(ds, run_id)


_PATH = typer.Argument(..., help="A file or a folder of files (searched recursively).")
_NAME = typer.Option(..., "--name", help="Dataset name.")


@app.command("av2")
def av2(path: Path = _PATH, name: str = _NAME):
    """Argoverse 2 logs: forecasting scenarios and sensor logs, both found under PATH; ego = AV."""
    _ingest("av2", path, name)


@app.command("av2-sensor")
def av2_sensor(path: Path = _PATH, name: str = _NAME):
    """Argoverse 2 sensor logs only (15-20 s, cuboids moved into the city frame by the ego pose)."""
    _ingest("av2-sensor", path, name)


@app.command("womd")
def womd(
    path: Path = _PATH,
    name: str = _NAME,
    verify_crc: bool = typer.Option(True, "--verify-crc/--no-verify-crc",
                                    help="Check each TFRecord payload's CRC-32C (the length CRC is always checked)."),
):
    """Waymo Open Motion Scenario TFRecords (decoded with protobuf, no TensorFlow)."""
    _ingest("womd", path, name, verify_crc=verify_crc)


@app.command("scenarionet")
def scenarionet(path: Path = _PATH, name: str = _NAME):
    """ScenarioNet pickles (nuScenes, nuPlan, Waymo, AV2 converters), read by a restricted unpickler."""
    _ingest("scenarionet", path, name)


@app.command("auto")
def auto(
    paths: List[Path] = typer.Argument(..., help="Files or folders of logs, each of any supported format."),
    name: Optional[str] = typer.Option(None, "--name", help="Name of the merged dataset (one path and format: "
                                                              "the dataset's own name)."),
    verify_crc: bool = typer.Option(True, "--verify-crc/--no-verify-crc", help="WOMD: check each TFRecord payload's CRC-32C."),
):
    """Detect each path's format (AV2 forecasting or sensor, WOMD, ScenarioNet) and ingest it.

    One dataset per path and format, named after the path (NAME-PATH[-SOURCE] with --name).

    With several datasets and --name, also their merge as dataset NAME."""
    from rad2cli.cli.progress import progress, progress_events
    from rad2cli.recipes.ingest import ingest_auto

    with progress("ingesting") as prog:
        parts, merged = ingest_auto(list(paths), name, on_event=progress_events(prog), verify_crc=verify_crc)
    for ds, run_id in parts:
        _done(ds, run_id)
    if merged is not None:
        _done(*merged)
