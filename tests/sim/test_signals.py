"""Traffic signals in the simulator: packed stop lines, red-light and false-stop checks
against hand-computed traces, the result columns, and PDM stopping for a red light."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rad2cli.data.clip import SIGNAL_STATES, TrafficSignal
from rad2cli.sim.env import EnvConfig
from rad2cli.sim.planners import ConstantVelocityPlanner, PDMClosedPlanner
from rad2cli.sim.results import metrics_table, rollout_table
from rad2cli.sim.rollout import run_closed_loop
from rad2cli.sim.scene import pack_scenes
from rad2cli.sim.signals import (CAUTION, GO, STOP, SceneSignals, SignalRules, _longest_run, line_coordinates,
                                 signal_infractions)

RED, YELLOW, GREEN = (SIGNAL_STATES.index(s) for s in ("stop", "caution", "go"))


def _signals(xy, heading, cls) -> SceneSignals:
    """One clip's signals: stop points (K, 2), headings (K,), classes (K, T)."""
    xy, cls = np.asarray(xy, float)[None], np.asarray(cls, np.int8)[None]
    K = xy.shape[1]
    z = np.zeros((1, K))
    return SceneSignals(xy, np.asarray(heading, float)[None], cls, np.ones((1, K), bool), z, z, np.ones((1, K), bool))


def _state(x, y=0.0, yaw=0.0, v=5.0):
    x = np.asarray(x, float)
    return np.stack([x, np.broadcast_to(y, x.shape), np.broadcast_to(yaw, x.shape), np.broadcast_to(v, x.shape)],
                    -1)[None]


def _run(state, sig, log_x=None, dt=0.1, rules=SignalRules()):
    T = state.shape[1]
    log_x = np.linspace(0.0, 30.0, T) if log_x is None else np.asarray(log_x, float)
    log = np.stack([log_x, np.zeros(T), np.zeros(T)], -1)[None]
    red, stop = signal_infractions(state, np.ones((1, T), bool), log, np.ones((1, T), bool), sig, np.array([0]), dt,
                                   rules)
    return bool(red[0]), bool(stop[0])


def test_line_coordinates_by_hand():
    # stop point (10, 0), lane heading +90°: u is along +y, w is to the left of +y, i.e. −x
    u, w, dyaw = line_coordinates(np.array([[[9.0, 3.0]]]), np.array([[np.pi]]), np.array([[[10.0, 0.0]]]),
                                  np.array([[np.pi / 2]]))
    assert u[0, 0, 0] == pytest.approx(3.0) and w[0, 0, 0] == pytest.approx(1.0)
    assert dyaw[0, 0, 0] == pytest.approx(np.pi / 2)


def test_running_a_red_light():
    x = [7.0, 8.0, 9.0, 9.5, 10.5, 11.5]  # crosses x = 10 between steps 3 and 4
    assert _run(_state(x), _signals([[10, 0]], [0.0], [[STOP] * 6])) == (True, False)
    assert _run(_state(x), _signals([[10, 0]], [0.0], [[STOP] * 4 + [GO] * 2])) == (False, False)  # green at step 4
    assert _run(_state(x), _signals([[10, 0]], [0.0], [[GO] * 4 + [STOP] * 2])) == (True, False)
    assert _run(_state(x), _signals([[10, 0]], [0.0], [[CAUTION] * 6])) == (False, False)  # yellow may be crossed
    assert _run(_state(x, y=2.5), _signals([[10, 0]], [0.0], [[STOP] * 6])) == (False, False)  # beside the line
    assert _run(_state(x[::-1], yaw=np.pi), _signals([[10, 0]], [0.0], [[STOP] * 6])) == (False, False)
    assert _run(_state(x[:3]), _signals([[10, 0]], [0.0], [[STOP] * 3])) == (False, False)  # never reaches it


def test_adjacent_lanes_the_nearest_line_counts():
    x = [8.0, 9.0, 10.5, 11.5]
    two = _signals([[10, 0], [10, 3.0]], [0.0, 0.0], [[STOP] * 4, [GO] * 4])  # own lane red, the next green
    assert _run(_state(x, y=1.4), two) == (True, False)  # w = 1.4 to the red line, -1.6 to the green one
    assert _run(_state(x, y=1.6), two) == (False, False)  # nearer the green lane's line


def test_false_stop_by_hand():
    dt = 0.1
    stand = _state([5.0] * 40, v=0.0)  # 4 s standing with the centre 5 m before the line
    green = _signals([[10, 0]], [0.0], [[GO] * 40])
    assert _run(stand, green, np.linspace(0, 20, 40), dt) == (False, True)
    assert _run(stand, green, np.linspace(0, 8, 40), dt) == (False, False)  # the log stopped too
    assert _run(stand, _signals([[10, 0]], [0.0], [[STOP] * 40]), None, dt) == (False, False)  # waiting at red
    assert _run(_state([1.0] * 40, v=0.0), green, None, dt) == (False, False)  # 9 m before: outside the zone
    assert _run(_state([5.0] * 25, v=0.0), _signals([[10, 0]], [0.0], [[GO] * 25]), np.linspace(0, 20, 25),
                dt) == (False, False)  # 2.5 s only
    # 30 standing steps (min_stop_s = 3 s at 0.1 s) make one, 29 do not
    v = np.array([0.0] * 30 + [5.0] * 10)
    assert _run(_state([5.0] * 40, v=v), green, np.linspace(0, 20, 40), dt) == (False, True)
    v = np.array([0.0] * 29 + [5.0] * 11)
    assert _run(_state([5.0] * 40, v=v), green, np.linspace(0, 20, 40), dt) == (False, False)


def test_longest_run():
    assert _longest_run(np.array([[1, 1, 0, 1, 1, 1], [0, 0, 0, 0, 0, 0]], bool)).tolist() == [3, 0]


def _lit_clip(make, states, stop_x=50.0, lane="lane0", clip_id="lit"):
    c = make(clip_id, steps=81, lead_gap=300.0)
    return replace(c, signals=(TrafficSignal("s1", lane, stop_x, 0.0, np.asarray(states, np.int8)),))


def test_pack_signals_heading_and_route(clip_factory):
    c = clip_factory("p", steps=81)
    c = replace(c, signals=(TrafficSignal("a", "lane0", 40.0, 0.5, np.full(81, RED, np.int8)),
                            TrafficSignal("b", "", 60.0, 3.5, np.full(81, GREEN, np.int8))))
    sig = pack_scenes([c, clip_factory("none")]).signals
    assert sig.mask.tolist() == [[True, True], [False, False]] and sig.has(np.array([0, 1])).tolist() == [True, False]
    np.testing.assert_allclose(sig.heading[0], [0.0, 0.0])  # lane0 runs along +x; b falls back on the route
    np.testing.assert_allclose(sig.route_s[0], [40.0, 60.0], atol=1e-6)  # the route starts at x = 0
    np.testing.assert_allclose(sig.route_lat[0], [0.5, 3.5], atol=1e-6)
    assert sig.cls[0, 0, 0] == STOP and sig.cls[0, 1, 5] == GO


@pytest.mark.parametrize("planner", ["pdm", "constant_velocity"])
def test_pdm_stops_for_a_red_light(clip_factory, planner):
    """A red light 50 m ahead for the whole clip: PDM stops before its line (no infraction);
    constant velocity drives through at 10 m/s (an infraction)."""
    scene = pack_scenes([_lit_clip(clip_factory, [RED] * 81)])
    p = PDMClosedPlanner() if planner == "pdm" else ConstantVelocityPlanner()
    res, _ = run_closed_loop(scene, p, EnvConfig(h_reuse=2))
    table = rollout_table(scene, res, planner=p.name)
    x = res.step_state[0, :, 0]
    front = np.nanmax(x) + 0.5 * scene.ego_size[0, 0]
    if planner == "pdm":
        assert front < 50.0 and res.step_state[0, 80, 3] < 1.0  # stopping, nose before the line
        assert table.ran_red.tolist() == [0.0] and table.false_stop.tolist() == [0.0]
    else:
        assert np.nanmax(x) > 60.0 and table.ran_red.tolist() == [1.0]
    m = metrics_table(table)
    assert m.loc[m.clips == "all", "RLR"].tolist() == [0.0 if planner == "pdm" else 1.0]


def test_pdm_proceeds_when_the_light_turns_green(clip_factory):
    states = [RED] * 40 + [GREEN] * 41  # green from 4 s on
    scene = pack_scenes([_lit_clip(clip_factory, states)])
    res, _ = run_closed_loop(scene, PDMClosedPlanner(), EnvConfig(h_reuse=2))
    x = res.step_state[0, :, 0]
    assert x[39] + 0.5 * scene.ego_size[0, 0] < 50.0  # held before the line while red
    assert np.nanmax(x) > 55.0  # then crossed it
    table = rollout_table(scene, res, planner="pdm")
    assert table.ran_red.tolist() == [0.0]


def test_yellow_it_can_stop_for(clip_factory):
    """Yellow from the start, 50 m ahead at 10 m/s (1 m/s² to stop): PDM stops; a yellow
    8 m ahead of the nose at 10 m/s (6.25 m/s² needed) it drives through."""
    scene = pack_scenes([_lit_clip(clip_factory, [YELLOW] * 81)])
    res, _ = run_closed_loop(scene, PDMClosedPlanner(), EnvConfig(h_reuse=2))
    assert np.nanmax(res.step_state[0, :, 0]) + 0.5 * scene.ego_size[0, 0] < 50.0
    near = pack_scenes([_lit_clip(clip_factory, [YELLOW] * 81, stop_x=10.25)])
    res, _ = run_closed_loop(near, PDMClosedPlanner(), EnvConfig(h_reuse=2))
    assert np.nanmax(res.step_state[0, :, 0]) > 20.0


def test_no_signals_no_columns(clip_factory):
    scene = pack_scenes([clip_factory("plain")])
    res, _ = run_closed_loop(scene, ConstantVelocityPlanner(), EnvConfig())
    table = rollout_table(scene, res)
    assert "ran_red" not in table and "RLR" not in metrics_table(table)


def test_mixed_scene_nan_for_clips_without_signals(clip_factory):
    scene = pack_scenes([_lit_clip(clip_factory, [RED] * 81), clip_factory("plain", lead_gap=300.0)])
    res, _ = run_closed_loop(scene, ConstantVelocityPlanner(), EnvConfig())
    table = rollout_table(scene, res)
    assert table.ran_red.tolist()[0] == 1.0 and np.isnan(table.ran_red.tolist()[1])
    m = metrics_table(table)
    assert m.loc[m.clips == "all", "RLR"].tolist() == [1.0]  # over the clip with signals only
