"""``rad2 view``: a run's recording, or a dataset clip, in the Rerun viewer."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

EVAL_FILE = "eval_recording.rrd"
"""An rl run's final evaluation rollouts (written by rad2cli.rl.train)."""


def view(
    target: str = typer.Argument(..., help="A run id (or unique prefix), or DATASET[@VERSION] with --clip."),
    clip: Optional[str] = typer.Option(None, "--clip", help="Only this clip."),
    web: bool = typer.Option(False, "--web", help="Serve the web viewer on 127.0.0.1:--port instead of a window."),
    port: int = typer.Option(9090, "--port", help="Web viewer port."),
    screenshot: Optional[Path] = typer.Option(None, "--screenshot", help="Write a PNG headless (needs Debian's mesa-vulkan-drivers) and exit."),
    at: Optional[float] = typer.Option(None, "--at", help="With --screenshot: sim_time (s) to show."),
    eval_: bool = typer.Option(False, "--eval", help="An rl run's evaluation rollouts (candidates coloured by "
                               "D's score) instead of its training curves."),
):
    """Show a run's recording or a dataset clip in the Rerun viewer.

    An rl run shows its training curves, one panel per metric group; --eval its evaluation rollouts.

    The viewer is bound to 127.0.0.1; no viewer process outlives this command."""
    import tempfile

    from rad2cli.cli.common import console
    from rad2cli.errors import Rad2InputError
    from rad2cli.tracking.runs import find_run
    from rad2cli.viz.viewer import open_viewer

    with tempfile.TemporaryDirectory(prefix="rad2-view-") as tmp:
        info = None
        if "@" not in target:
            try:
                info = find_run(target)
            except Rad2InputError:
                info = None
        if info is not None:
            rrd = _run_recording(info, clip, eval_, Path(tmp))
        elif eval_:
            raise Rad2InputError("--eval needs an rl run, not a dataset", field="eval")
        else:
            rrd = _dataset_recording(target, clip, Path(tmp))
        rl_curves = info is not None and info.get("command") == "rl" and not eval_
        if rl_curves and (Path(info["path"]) / EVAL_FILE).is_file():
            # a hint, not an error: on stdout, so that a failing viewer's stderr stays one line
            console().print(f"evaluation rollouts: rad2 view {info['id']} --eval", markup=False)
        if web:
            console(stderr=True).print(f"web viewer on http://127.0.0.1:{port} (Ctrl-C to stop)")
        code = open_viewer(rrd, web=web, port=port, screenshot=screenshot, at_s=at)
        if screenshot is not None:
            console().print(f"wrote {screenshot}")
        raise typer.Exit(code if code in (0, 130) else code)


def _dataset_recording(target: str, clip: str | None, tmp: Path) -> Path:
    """A recording of one clip of dataset ``target`` (with its curation statistics, if any)."""
    from rad2cli.data.store import open_dataset
    from rad2cli.errors import Rad2InputError
    from rad2cli.viz.recording import Recorder
    from rad2cli.viz.scene import log_clip

    ds = open_dataset(target)
    if clip is None:
        raise Rad2InputError(f"{target!r} is a dataset: name a clip with --clip (e.g. {ds.clip_ids[0]})",
                             field="clip")
    c = ds.clip(clip)
    rrd = tmp / "clip.rrd"
    stats = ds.clip_statistics(c.clip_id)
    with Recorder(rrd, f"{ds.ref}/{c.clip_id}", "dataset") as rec:
        log_clip(rec, c)
        if stats:  # a curated dataset: the clip's rollout statistics beside it
            import rerun as rr

            text = "\n".join(f"- **{k}**: {v:.3f}" if isinstance(v, float) else f"- **{k}**: {v}"
                             for k, v in stats.items())
            rec.stream.log("curation/clip", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
    return rrd


def _run_recording(info: dict, clip: str | None, eval_: bool, tmp: Path) -> Path:
    """The recording ``rad2 view`` shows for a run: its ``recording.rrd``; for an rl run its
    whole metrics table laid out in panels (the live recording closes before the final
    evaluation is logged), or with ``eval_`` its ``eval_recording.rrd``. ``clip`` cuts one
    clip out of a recording of rollouts."""
    from rad2cli.errors import Rad2InputError

    run = Path(info["path"])
    if eval_:
        rrd = run / EVAL_FILE
        if not rrd.is_file():
            raise Rad2InputError(f"run {info['id']} ({info.get('command')}) recorded no evaluation rollouts: "
                                 "--eval shows an rl run's", file=rrd, field="eval")
    elif info.get("command") == "rl":
        if clip is not None:
            raise Rad2InputError("an rl run's recording holds training curves: add --eval to pick a clip of its "
                                 "evaluation rollouts", field="clip")
        from rad2cli.tracking.metrics_log import read_metrics_table

        table = read_metrics_table(run)
        if table.num_rows:
            from rad2cli.viz.training import training_recording

            return training_recording(table, tmp / "training.rrd", info["id"])
        rrd = run / "recording.rrd"  # nothing logged yet: the live recording, if any
    else:
        rrd = run / "recording.rrd"
    if not rrd.is_file():
        raise Rad2InputError("run has no recording", file=rrd, field="recording")
    if clip is not None:
        from rad2cli.viz.select import filter_clip

        rrd = filter_clip(rrd, clip, tmp / "clip.rrd")
    return rrd


def register(root: typer.Typer) -> None:
    root.command("view")(view)
