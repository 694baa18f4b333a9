"""Recordings written by rad2cli.viz, read back with Rerun's own reader."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from rad2cli.errors import Rad2InputError
from rad2cli.viz.inspect import is_truncated, summary, verify
from rad2cli.viz.recording import Recorder, rerun_version
from rad2cli.viz.scene import bev_composite, box_polygons, log_clip, log_rollout, score_colors
from rad2cli.viz.training import log_metrics_table, log_training_scalars

REPO = Path(__file__).resolve().parents[2]
STEPS, M = 20, 4  # the sizes of conftest.small_trace / small_clip


def _column(rrd: Path, entity: str, component: str) -> list:
    """All temporal values of ``component`` (a column-name substring) of ``entity``, row order."""
    values = []
    for ch in RrdReader(rrd).stream().to_chunks():
        if ch.entity_path.lstrip("/") != entity or ch.is_static:
            continue
        batch = ch.to_record_batch()
        names = [n for n in batch.schema.names if component in n]
        assert names, f"{component} not in {batch.schema.names}"
        values += batch.column(names[0]).to_pylist()
    return values


def test_strict_mode_is_on():
    assert rr.strict_mode()
    assert rerun_version() == rr.__version__


def test_clip_recording(tmp_path, make_clip):
    with Recorder(tmp_path, "ds-1", "dataset") as rec:
        log_clip(rec, make_clip())
    rrd = tmp_path / "recording.rrd"
    s = summary(rrd)
    e = s["entities"]
    assert s["recording_id"] == "ds-1" and s["application_id"] == "rad2"
    assert s["timelines"] == ["sim_time"]
    assert not s["truncated"]
    for kind in ("lane_center", "lane_boundary", "route", "drivable_area"):
        assert e[f"world/map/{kind}"] == {"rows": 0, "static_rows": 1, "timelines": []}
    # one row per step per kind, even where the pedestrian is not yet observed (empty row)
    assert e["world/agents/vehicle"]["rows"] == STEPS
    assert e["world/agents/pedestrian"]["rows"] == STEPS
    assert e["world/ego"]["rows"] == STEPS
    assert e["world/ego_path"]["static_rows"] == 1
    # the pedestrian appears at step 5: rows 0-4 hold no strip
    ped = _column(rrd, "world/agents/pedestrian", "strips")
    assert [len(r or []) for r in ped] == [0] * 5 + [1] * (STEPS - 5)
    # boxes are closed polygons
    ego = _column(rrd, "world/ego", "strips")
    assert np.allclose(ego[0][0][0], ego[0][0][-1])
    # drivable area polygon closed: 4 corners + the first again
    road = [ch for ch in RrdReader(rrd).stream().to_chunks() if ch.entity_path == "/world/map/drivable_area"][0]
    strips = road.to_record_batch().column([n for n in road.to_record_batch().schema.names if "strips" in n][0])
    assert len(strips.to_pylist()[0][0]) == 5
    ok, msg = verify(rrd)
    assert ok, msg


def test_rollout_recording(tmp_path, make_trace):
    trace = make_trace()
    assert trace.candidates.shape[:2] == (STEPS, M)
    decisions = int((trace.chosen >= 0).sum())
    with Recorder(tmp_path / "sim.rrd", "sim-1", "sim") as rec:
        log_rollout(rec, trace)
    rrd = tmp_path / "sim.rrd"
    e = summary(rrd)["entities"]
    w = "sim/c0/0"
    for name in ("ego", "ego_path", "ego_log", "agents/vehicle", "agents/pedestrian"):
        assert e[f"{w}/{name}"]["rows"] == STEPS, name
        assert e[f"{w}/{name}"]["timelines"] == ["sim_time"]
    assert e[f"{w}/candidates"]["rows"] == decisions
    assert e[f"{w}/chosen"]["rows"] == decisions
    for b in ("reference", "warped"):
        assert e[f"bev/c0/0/{b}"]["rows"] == STEPS
    assert e["bev/c0/0/warped/candidates"]["rows"] == decisions
    assert e["metrics/c0/0/ttc"]["rows"] == STEPS
    assert e["metrics/c0/0/progress"]["rows"] == STEPS
    assert e["events/c0/0"]["rows"] == len(trace.events)
    # M candidates per decision, each ego + Tp points, coloured by score
    cands = _column(rrd, f"{w}/candidates", "strips")
    assert [len(r) for r in cands] == [M] * decisions
    assert len(cands[0][0]) == trace.candidates.shape[2] + 1
    colors = _column(rrd, f"{w}/candidates", "colors")
    best = int(trace.chosen[0])
    worst = int(np.argmin(trace.scores[0]))
    assert colors[0][best] != colors[0][worst]
    # collisions are WARN, the rest INFO
    levels = _column(rrd, "events/c0/0", "level")
    assert [lv[0] for lv in levels] == ["WARN", "INFO"]
    ttc = _column(rrd, "metrics/c0/0/ttc", "scalars")
    assert np.allclose([v[0] for v in ttc], trace.ttc)
    ok, msg = verify(rrd)
    assert ok, msg


def test_training_scalars_and_metrics_table(tmp_path):
    with Recorder(tmp_path, "train-1", "train") as rec:
        for step in range(5):
            log_training_scalars(rec, step, {"loss/policy": 1.0 / (step + 1), "entropy": 0.5})
        df = pd.DataFrame({"step": [3, 1, 2, 1, 7], "name": ["eval/ttc", "eval/ttc", "eval/ttc", "lr", "lr"],
                           "value": [1.0, 2.0, 3.0, 4.0, 5.0]})
        assert log_metrics_table(rec, df) == 2
    rrd = tmp_path / "recording.rrd"
    s = summary(rrd)
    assert s["timelines"] == ["train_step"]
    e = s["entities"]
    assert e["train/loss/policy"]["rows"] == 5 and e["train/entropy"]["rows"] == 5
    assert e["train/eval/ttc"]["rows"] == 3 and e["train/lr"]["rows"] == 2
    assert [v[0] for v in _column(rrd, "train/eval/ttc", "scalars")] == [2.0, 3.0, 1.0]  # sorted by step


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
        from conftest import small_trace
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


def test_geometry_and_colours():
    poly = box_polygons(1.0, 2.0, np.pi / 2, 4.0, 2.0)
    assert poly.shape == (6, 2) and np.allclose(poly[0], poly[-1])
    assert np.allclose(poly[2], [1.0, 4.0], atol=1e-5)  # nose points along yaw = +y
    c = score_colors(np.array([0.0, 0.5, 1.0]))
    assert c.shape == (3, 4) and c.dtype == np.uint8
    assert c[2, 0] > c[0, 0] and c[2, 1] > c[0, 1]  # purple → yellow
    bev = np.zeros((8, 4, 4), np.uint8)
    bev[0] = 255
    bev[4, 0, 0] = 255
    channels = ("drivable", "lane_center", "lane_boundary", "route", "vehicle", "pedestrian_cyclist", "agent_vx", "agent_vy")
    img = bev_composite(bev, channels)
    assert img.shape == (4, 4, 3)
    assert tuple(img[1, 1]) == (70, 70, 70) and tuple(img[0, 0]) == (60, 110, 255)
    learned = bev_composite(np.random.default_rng(0).normal(size=(2, 16, 4, 4)).astype(np.float32), channels)
    assert learned.shape == (2, 4, 4, 3)


def test_viz_does_not_import_torch():
    code = ("import sys, rad2cli.viz.recording, rad2cli.viz.scene, rad2cli.viz.training, "
            "rad2cli.viz.inspect, rad2cli.viz.viewer; assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


def test_bev_images_only_where_recorded(tmp_path, make_trace):
    trace = make_trace()
    trace.bev_mask = np.arange(STEPS) % 4 == 0
    with Recorder(tmp_path / "sim.rrd", "sim-2", "sim") as rec:
        log_rollout(rec, trace)
    e = summary(tmp_path / "sim.rrd")["entities"]
    for b in ("reference", "warped"):
        assert e[f"bev/c0/0/{b}"]["rows"] == int(trace.bev_mask.sum())
    assert e["sim/c0/0/ego"]["rows"] == STEPS


def test_bev_images_are_placed_in_metres(tmp_path, make_trace):
    trace = make_trace()
    with Recorder(tmp_path / "m.rrd", "m", "sim") as rec:
        log_rollout(rec, trace)
    cfg = trace.bev_config
    found = {}
    for ch in RrdReader(tmp_path / "m.rrd").stream().to_chunks():
        if ch.entity_path.lstrip("/") == "bev/c0/0/reference" and ch.is_static:
            batch = ch.to_record_batch()
            for n in batch.schema.names:
                for key in ("scale", "translation"):
                    if n.endswith(f":{key}"):
                        found[key] = np.asarray(batch.column(n).to_pylist()[0]).reshape(-1)
    assert np.allclose(found["scale"][:2], cfg.resolution_m)
    # the ego's pixel lands on the origin: px * res + translation = 0
    assert np.allclose(np.array([cfg.ego_col_px, cfg.ego_row_px]) * cfg.resolution_m + found["translation"][:2], 0)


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
