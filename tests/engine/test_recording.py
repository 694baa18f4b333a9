"""``rad2cli/engine/recording.py``: rollout traces into a run's recording, and nothing (no
failure) on a machine without the viewer package."""

from __future__ import annotations


def test_stages_record_nothing_without_the_viewer_package(tmp_path):
    """On a machine without rerun-sdk (a GPU image, say) the stages skip their recordings
    instead of failing: importing the recorder is what tells them."""
    import subprocess
    import sys

    code = f"""
import sys
sys.modules["rerun"] = None  # as if rerun-sdk were not installed
try:
    import rad2cli.viz.recording
    raise SystemExit("imported")
except ImportError:
    pass
from rad2cli.engine.recording import record_traces
record_traces({str(tmp_path / 'a.rrd')!r}, "run", [])
import pandas as pd
from rad2cli.ablate.summary import record_curves
record_curves({str(tmp_path / 'b.rrd')!r}, "run", pd.DataFrame({{"m": [1, 2], "CR": [0.1, 0.2]}}), ("m",), ("CR",))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert not (tmp_path / "a.rrd").exists() and not (tmp_path / "b.rrd").exists()


def test_each_trace_is_a_scene_of_the_recording(tmp_path):
    from tiny_scenes import STEPS, small_trace

    from rad2cli.engine.recording import record_traces
    from rad2cli.viz.inspect import summary

    rrd = tmp_path / "recording.rrd"
    record_traces(rrd, "sim-1", [small_trace("ca"), small_trace("cb", rollout=2)])
    s = summary(rrd)
    assert s["recording_id"] == "sim-1" and not s["truncated"]
    assert s["entities"]["sim/ca/0/ego"]["rows"] == STEPS and s["entities"]["sim/cb/2/ego"]["rows"] == STEPS
    assert not any(k.startswith("sim/ca/2") or k.startswith("sim/cb/0") for k in s["entities"])
