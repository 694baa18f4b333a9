"""Rollout traces into a run's Rerun recording (``recording.rrd``)."""

from __future__ import annotations


def record_traces(path, run_id: str, traces) -> None:
    """Write rollout traces into the run's Rerun recording (none without the viewer package)."""
    try:
        from rad2cli.viz.recording import Recorder
        from rad2cli.viz.scene import log_rollout
    except ImportError:
        return

    with Recorder(path, run_id, "sim") as rec:
        for tr in traces:
            log_rollout(rec, tr)
