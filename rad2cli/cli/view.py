"""``rad2 view``: a run's recording, or a dataset clip, in the Rerun viewer."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def view(
    target: str = typer.Argument(..., help="A run id (or unique prefix), or DATASET[@VERSION] with --clip."),
    clip: Optional[str] = typer.Option(None, "--clip", help="Only this clip."),
    web: bool = typer.Option(False, "--web", help="Serve the web viewer on 127.0.0.1:--port instead of a window."),
    port: int = typer.Option(9090, "--port", help="Web viewer port."),
    screenshot: Optional[Path] = typer.Option(None, "--screenshot", help="Write a PNG headless (needs Debian's mesa-vulkan-drivers) and exit."),
    at: Optional[float] = typer.Option(None, "--at", help="With --screenshot: sim_time (s) to show."),
):
    """Show a run's recording or a dataset clip in the Rerun viewer.

    The viewer is bound to 127.0.0.1; no viewer process outlives this command."""
    import tempfile

    from rad2cli.cli.common import console
    from rad2cli.errors import Rad2InputError
    from rad2cli.tracking.runs import find_run
    from rad2cli.viz.viewer import open_viewer

    with tempfile.TemporaryDirectory(prefix="rad2-view-") as tmp:
        rrd = None
        info = None
        if "@" not in target:
            try:
                info = find_run(target)
            except Rad2InputError:
                info = None
        if info is not None:
            rrd = Path(info["path"]) / "recording.rrd"
            if not rrd.is_file():
                raise Rad2InputError("run has no recording", file=rrd, field="recording")
            if clip is not None:
                from rad2cli.viz.select import filter_clip

                rrd = filter_clip(rrd, clip, Path(tmp) / "clip.rrd")
        else:
            from rad2cli.data.store import open_dataset

            ds = open_dataset(target)
            if clip is None:
                raise Rad2InputError(f"{target!r} is a dataset: name a clip with --clip (e.g. {ds.clip_ids[0]})",
                                     field="clip")
            c = ds.clip(clip)
            from rad2cli.viz.recording import Recorder
            from rad2cli.viz.scene import log_clip

            rrd = Path(tmp) / "clip.rrd"
            stats = ds.clip_statistics(c.clip_id)
            with Recorder(rrd, f"{ds.ref}/{c.clip_id}", "dataset") as rec:
                log_clip(rec, c)
                if stats:  # a curated dataset: the clip's rollout statistics beside it
                    import rerun as rr

                    text = "\n".join(f"- **{k}**: {v:.3f}" if isinstance(v, float) else f"- **{k}**: {v}"
                                     for k, v in stats.items())
                    rec.stream.log("curation/clip", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN),
                                   static=True)
        if web:
            console(stderr=True).print(f"web viewer on http://127.0.0.1:{port} (Ctrl-C to stop)")
        code = open_viewer(rrd, web=web, port=port, screenshot=screenshot, at_s=at)
        if screenshot is not None:
            console().print(f"wrote {screenshot}")
        raise typer.Exit(code if code in (0, 130) else code)


def register(root: typer.Typer) -> None:
    root.command("view")(view)
