"""``rad2cli/viz/recording.py``: the Recorder (strict mode, one stream per recorder, the blueprint
written at close), read back with Rerun's own reader."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import rerun as rr
from rerun.chunk import RrdReader

from rad2cli.viz.inspect import summary
from rad2cli.viz.recording import Recorder, rerun_version
from rad2cli.viz.scene import log_clip, log_rollout

REPO = Path(__file__).resolve().parents[2]

def test_strict_mode_is_on():
    assert rr.strict_mode()
    assert rerun_version() == rr.__version__


def test_two_recorders_in_one_process_do_not_mix(tmp_path, make_clip, make_trace):
    a = Recorder(tmp_path / "a.rrd", "a", "dataset")
    b = Recorder(tmp_path / "b.rrd", "b", "sim")
    log_clip(a, make_clip("ca"))
    log_rollout(b, make_trace("cb"))
    b.close()
    a.close()
    a.close()  # idempotent
    ea, eb = summary(tmp_path / "a.rrd")["entities"], summary(tmp_path / "b.rrd")["entities"]
    assert any(k.startswith("world/") for k in ea) and not any(k.startswith("sim/") for k in ea)
    assert any(k.startswith("sim/cb/") for k in eb) and not any(k.startswith("world/") for k in eb)


def test_blueprint_is_stored(tmp_path, make_trace):
    with Recorder(tmp_path, "bp", "sim") as rec:
        log_rollout(rec, make_trace())
        log_rollout(rec, make_trace(rollout=1))
    reader = RrdReader(tmp_path / "recording.rrd")
    # the generic layout written at open, then the per-scene tabs written at close
    assert len(reader.blueprints()) == 2
    per_store = []
    for store in reader.blueprints():
        names = set()
        for ch in reader.stream(store=store).to_chunks():
            batch = ch.to_record_batch()
            for n in batch.schema.names:
                if n.endswith(":display_name"):
                    names |= {str(v[0]) for v in batch.column(n).to_pylist() if v}
        per_store.append(names)
    assert any({"c0 #0", "c0 #1", "BEV reference (m)", "BEV warped (m)", "TTC / progress", "events"} <= n for n in per_store)


def test_viz_does_not_import_torch():
    code = ("import sys, rad2cli.viz.recording, rad2cli.viz.scene, rad2cli.viz.training, "
            "rad2cli.viz.inspect, rad2cli.viz.viewer; assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
