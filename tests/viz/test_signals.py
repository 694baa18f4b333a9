"""Stop lines coloured by signal state in the viewer's scene, read back from the recording."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from rerun.chunk import RrdReader

from rad2cli.data.clip import SIGNAL_STATES, TrafficSignal
from rad2cli.viz.recording import Recorder
from rad2cli.viz.scene import log_clip, log_rollout
from rad2cli.viz.signals import CLASS_COLORS, stop_lines

RED, YELLOW, GREEN, ARROW_GO = (SIGNAL_STATES.index(s) for s in ("stop", "caution", "go", "arrow_go"))


def _rows(rrd, entity: str, component: str) -> list:
    out = []
    for ch in RrdReader(rrd).stream().to_chunks():
        if ch.entity_path.lstrip("/") == entity and not ch.is_static:
            batch = ch.to_record_batch()
            out += batch.column([n for n in batch.schema.names if component in n][0]).to_pylist()
    return out


def _rgba(c) -> int:
    r, g, b = (int(v) for v in c)
    return (r << 24) | (g << 16) | (b << 8) | 255


@pytest.fixture
def lit_clip(clip_factory):
    c = clip_factory("lit", steps=60, lead_gap=300.0)
    a = np.array([RED] * 20 + [YELLOW] * 10 + [GREEN] * 30, np.int8)
    b = np.array([0] * 30 + [ARROW_GO] * 30, np.int8)
    return replace(c, signals=(TrafficSignal("a", "lane0", 30.0, 0.0, a), TrafficSignal("b", "", 30.0, 3.5, b)))


def test_stop_lines_cross_the_lane(lit_clip):
    e = lit_clip.ego_index
    lines = stop_lines(lit_clip, np.stack([lit_clip.x[e], lit_clip.y[e]], -1), lit_clip.yaw[e])
    # lane0 runs along +x: its line is x = 30 from y = -1.9 to 1.9; b has no lane, the ego heads +x too
    np.testing.assert_allclose(lines[0], [[30.0, -1.9], [30.0, 1.9]], atol=1e-5)
    np.testing.assert_allclose(lines[1], [[30.0, 1.6], [30.0, 5.4]], atol=1e-5)


def test_clip_recording_colours_stop_lines_by_state(tmp_path, lit_clip):
    with Recorder(tmp_path, "lit", "dataset") as rec:
        log_clip(rec, lit_clip)
    rrd = tmp_path / "recording.rrd"
    strips = _rows(rrd, "world/signals", "strips")
    colors = _rows(rrd, "world/signals", "colors")
    assert len(strips) == 60 and all(len(r) == 2 for r in strips)  # a row per step, a strip per signal
    np.testing.assert_allclose(strips[0][0], [[30.0, -1.9], [30.0, 1.9]], atol=1e-5)
    red, yellow, green, grey = (_rgba(CLASS_COLORS[k]) for k in (1, 2, 3, 0))
    assert [r[0] for r in colors] == [red] * 20 + [yellow] * 10 + [green] * 30
    assert [r[1] for r in colors] == [grey] * 30 + [green] * 30  # a green arrow shows green


def test_rollout_recording_has_the_stop_lines(tmp_path, lit_clip):
    from rad2cli.sim.env import EnvConfig
    from rad2cli.sim.planners import PDMClosedPlanner
    from rad2cli.sim.rollout import run_closed_loop
    from rad2cli.sim.scene import pack_scenes

    _, traces = run_closed_loop(pack_scenes([lit_clip]), PDMClosedPlanner(), EnvConfig(), trace_envs=[0])
    with Recorder(tmp_path, "run", "sim") as rec:
        log_rollout(rec, traces[0])
    colors = _rows(tmp_path / "recording.rrd", "sim/lit/0/signals", "colors")
    T = len(traces[0].ego_pose)
    assert len(colors) == T and colors[0][0] == _rgba(CLASS_COLORS[1]) and colors[-1][0] == _rgba(CLASS_COLORS[3])
