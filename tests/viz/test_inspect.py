"""``rad2cli/viz/inspect.py``: a recording's summary (entities, rows, timelines) and whether it
is truncated — cut bytes, a killed writer — with what was written before still readable."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from tiny_scenes import STEPS

from rad2cli.errors import Rad2InputError
from rad2cli.viz.inspect import is_truncated, summary, verify
from rad2cli.viz.recording import Recorder
from rad2cli.viz.scene import log_rollout

REPO = Path(__file__).resolve().parents[2]


def test_truncated_bytes_detected(tmp_path, make_trace):
    with Recorder(tmp_path, "t", "sim") as rec:
        log_rollout(rec, make_trace())
    rrd = tmp_path / "recording.rrd"
    assert not is_truncated(rrd)
    data = rrd.read_bytes()
    for cut in (len(data) - 3, len(data) // 2, 10):
        bad = tmp_path / f"cut{cut}.rrd"
        bad.write_bytes(data[:cut])
        assert is_truncated(bad), cut
    ok, msg = verify(tmp_path / f"cut{len(data) // 2}.rrd")
    assert not ok and "footer" in msg.lower()
    with pytest.raises(Rad2InputError):
        is_truncated(tmp_path / "missing.rrd")


def test_killed_writer_detected(tmp_path):
    rrd = tmp_path / "killed.rrd"
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from tiny_scenes import small_trace
        from rad2cli.viz.recording import Recorder
        from rad2cli.viz.training import log_training_scalars
        rec = Recorder({str(rrd)!r}, "killed", "train")
        from rad2cli.viz.scene import log_rollout
        log_rollout(rec, small_trace())
        rec.stream.flush()
        print("ready", flush=True)
        step = 0
        while True:
            log_training_scalars(rec, step, {{"loss": 1.0}})
            rec.stream.flush()
            step += 1
            time.sleep(0.005)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert is_truncated(rrd)
    s = summary(rrd)  # what was written before the kill is still readable
    assert s["truncated"]
    assert s["entities"]["sim/c0/0/ego"]["rows"] == STEPS
    assert s["entities"]["train/loss"]["rows"] > 0
    ok, msg = verify(rrd)
    assert not ok
