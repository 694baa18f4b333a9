"""The baseline planners (rad2cli.sim.planners) against hand-computed answers on straight clips."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.sim.collision import boxes_overlap
from rad2cli.sim.env import BEVWarpEnv, EnvConfig
from rad2cli.sim.metrics import path_headings
from rad2cli.sim.planners import (PLANNERS, ConstantVelocityPlanner, LogReplayPlanner, PDMClosedPlanner,
                                  PDMConfig, extrapolate_invalid, make_planner)
from rad2cli.sim.rollout import run_closed_loop
from rad2cli.sim.scene import pack_scenes

K8 = np.arange(1, 9)  # waypoint index: 0.5 s apart, 8 of them (the default PlanConfig)


def _crossing(straight_clip, steps=81):
    """Free road, except a car at x = 30 crossing it from y = +8 towards -y at 4 m/s."""
    c = straight_clip("cross", steps=steps, lead_gap=200.0)
    t = np.arange(steps) * 0.1
    x, y, vx, vy, yaw = c.x.copy(), c.y.copy(), c.vx.copy(), c.vy.copy(), c.yaw.copy()
    x[2], y[2], vx[2], vy[2], yaw[2] = 30.0, 8.0 - 4.0 * t, 0.0, -4.0, -np.pi / 2
    length, width, kinds = c.length.copy(), c.width.copy(), c.kinds.copy()
    length[2], width[2], kinds[2] = 4.5, 2.0, "vehicle"
    return replace(c, x=x, y=y, vx=vx, vy=vy, yaw=yaw, length=length, width=width, kinds=kinds,
                   valid=np.ones_like(c.valid))


# ---------------------------------------------------------------- extrapolate_invalid


def test_extrapolate_invalid_continues_the_last_step():
    traj = np.full((4, 4, 2), 99.0)  # 99: garbage past the valid prefix
    traj[0] = [[1, 0], [2, 0], [3, 0], [4, 0]]
    traj[1, :2] = [[1, 0], [3, 1]]
    traj[2, :1] = [[2, 2]]
    mask = np.array([[1, 1, 1, 1], [1, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0]], bool)
    before = traj.copy()
    out = extrapolate_invalid(traj, mask)
    np.testing.assert_array_equal(traj, before)  # the input is not modified
    expected = np.array([
        [[1, 0], [2, 0], [3, 0], [4, 0]],  # all valid: unchanged
        [[1, 0], [3, 1], [5, 2], [7, 3]],  # step (2, 1) continued
        [[2, 2], [4, 4], [6, 6], [8, 8]],  # one valid: its step from the origin (the ego)
        [[0, 0], [0, 0], [0, 0], [0, 0]],  # none valid: stay at the ego
    ], float)
    np.testing.assert_array_equal(out, expected)
    # a row with no valid waypoint takes first_step when given (the others ignore it)
    out = extrapolate_invalid(traj, mask, first_step=np.full((4, 2), [0.5, -1.0]))
    np.testing.assert_array_equal(out[:3], expected[:3])
    np.testing.assert_array_equal(out[3], np.outer(np.arange(1, 5), [0.5, -1.0]))


# ---------------------------------------------------------------- log replay


def test_log_replay_is_the_logged_future_in_the_simulated_ego_frame(clip_factory):
    # ego logged at x = 10 t, y = 0; put the simulated ego at (2, 1) facing +y
    scene = pack_scenes([clip_factory("a")])
    env = BEVWarpEnv(scene, [0], EnvConfig())
    env.state[0, :3] = [2.0, 1.0, np.pi / 2]
    cand, scores = LogReplayPlanner().plan(None, env, np.array([0]))
    assert cand.shape == (1, 1, 8, 2) and scores.tolist() == [[1.0]]
    # logged point (5k, 0): local x = dy = -1, local y = -(dx) = 2 - 5k
    expected = np.stack([np.full(8, -1.0), 2.0 - 5.0 * K8], -1)
    np.testing.assert_allclose(cand[0, 0], expected, atol=1e-5)


def test_log_replay_extrapolates_past_the_clip_end(clip_factory):
    # 81 steps (last 80); at step 70 only the waypoints at steps 75 and 80 are logged
    scene = pack_scenes([clip_factory("a")])
    env = BEVWarpEnv(scene, [0], EnvConfig(), start_step=70)
    traj, mask = env.logged_future([0])
    assert mask[0].tolist() == [True, True] + [False] * 6
    np.testing.assert_allclose(traj[0, 2:, 0], 10.0, atol=1e-5)  # the log is clamped at its end ...
    cand, _ = LogReplayPlanner().plan(None, env, np.array([0]))
    np.testing.assert_allclose(cand[0, 0], np.stack([5.0 * K8, np.zeros(8)], -1), atol=1e-5)  # ... the plan goes on
    # within 0.5 s of the end no waypoint is logged: on at the current speed, not a stop at the origin
    env = BEVWarpEnv(scene, [0], EnvConfig(), start_step=77)
    env.state[0, 3] = 8.0
    assert not env.logged_future([0])[1].any()
    cand, _ = LogReplayPlanner().plan(None, env, np.array([0]))
    np.testing.assert_allclose(cand[0, 0], np.stack([4.0 * K8, np.zeros(8)], -1), atol=1e-9)


# ---------------------------------------------------------------- constant velocity


def test_constant_velocity_is_v_t_straight_ahead(clip_factory):
    scene = pack_scenes([clip_factory("a"), clip_factory("b", speed=4.0)])
    env = BEVWarpEnv(scene, [0, 1], EnvConfig())
    env.state[0, 2] = 1.0  # the heading does not matter: the plan is in the ego frame
    cand, scores = ConstantVelocityPlanner().plan(None, env, np.array([1, 0]))
    assert cand.shape == (2, 1, 8, 2) and scores.tolist() == [[1.0], [1.0]]
    t = 0.5 * K8
    np.testing.assert_allclose(cand[:, 0, :, 0], np.stack([4.0 * t, 10.0 * t]))  # order of idx
    np.testing.assert_array_equal(cand[..., 1], 0.0)


# ---------------------------------------------------------------- PDM-Closed


def test_pdm_on_a_free_road_picks_the_top_speed_fraction(clip_factory):
    scene = pack_scenes([clip_factory("free", lead_gap=200.0)])  # the lead is out of reach
    env = BEVWarpEnv(scene, [0], EnvConfig())
    cfg = PDMConfig()
    cand, scores = PDMClosedPlanner(cfg).plan(None, env, np.array([0]))
    F, O = len(cfg.speed_fractions), len(cfg.lateral_offsets_m)
    assert cand.shape == (1, F * O, 8, 2) and scores.shape == (1, F * O)
    # at the speed limit (the logged 10 m/s) the top fraction cruises: full progress, TTC, comfort
    top = np.arange((F - 1) * O, F * O)
    np.testing.assert_allclose(scores[0, top], 1.0)
    assert (scores[0, : (F - 1) * O] < 1.0).all()
    assert int(np.argmax(scores[0])) // O == F - 1
    # 10 m/s for 4 s from the centreline; the offset proposals end at their offset
    np.testing.assert_allclose(cand[0, top, -1, 0], 40.0, atol=0.1)
    np.testing.assert_allclose(cand[0, top, -1, 1], cfg.lateral_offsets_m, atol=1e-6)
    # scores fall with the speed fraction (progress); the offsets tie
    by_fraction = scores[0].reshape(F, O)
    assert (np.diff(by_fraction[:, 0]) > 0).all() and (by_fraction == by_fraction[:, :1]).all()


def test_pdm_stops_short_of_a_stopped_lead_in_lane(clip_factory):
    scene = pack_scenes([clip_factory("stopped", lead_gap=25.0, lead_speed=0.0)])
    env = BEVWarpEnv(scene, [0], EnvConfig())
    cand, scores = PDMClosedPlanner().plan(None, env, np.array([0]))
    # every proposal brakes behind the lead: front bumper (x + 2.25) short of its rear (25 - 2.25)
    assert (cand[0, :, :, 0] + 2.25 < 22.75).all()
    assert (scores[0] > 0).all()  # no proposal collides, none is vetoed
    res, _ = run_closed_loop(scene, PDMClosedPlanner(), EnvConfig())
    assert not res.collided[0] and res.progress[0] < 25.0 - 4.5


def test_pdm_vetoes_proposals_that_hit_a_crossing_car(clip_factory):
    scene = pack_scenes([_crossing(clip_factory)])
    env = BEVWarpEnv(scene, [0], EnvConfig())
    cand, scores = PDMClosedPlanner().plan(None, env, np.array([0]))
    P = cand.shape[1]
    # independent check: the candidates, linearly densified to 0.1 s, against the car's known motion
    td = 0.1 * np.arange(1, 41)
    tk = np.concatenate([[0.0], 0.5 * K8])
    pts = np.concatenate([np.zeros((P, 1, 2)), cand[0]], 1)
    dense = np.stack([np.stack([np.interp(td, tk, pts[p, :, j]) for j in range(2)], -1) for p in range(P)])
    ego = np.concatenate([dense, path_headings(dense)[..., None], np.broadcast_to([4.5, 2.0], (P, 40, 2))], -1)
    car = np.stack([np.full(40, 30.0), 8.0 - 4.0 * td, np.full(40, -np.pi / 2), np.full(40, 4.5), np.full(40, 2.0)], -1)
    hits = boxes_overlap(ego, car[None]).any(1)
    # the two fastest proposals on the centreline and to the right arrive as the car crosses there
    assert np.flatnonzero(hits).tolist() == [12, 13]
    np.testing.assert_array_equal(scores[0, hits], 0.0)
    assert (scores[0, ~hits] > 0).all()
    assert not hits[np.argmax(scores[0])]
    res, _ = run_closed_loop(scene, PDMClosedPlanner(), EnvConfig())
    assert not res.collided[0]
    res_cv, _ = run_closed_loop(scene, ConstantVelocityPlanner(), EnvConfig())
    assert res_cv.collided[0]  # the scenario is a real threat: cruising on hits the car


# ---------------------------------------------------------------- registry


def test_make_planner_builds_each_and_refuses_unknown_names():
    for name, cls in PLANNERS.items():
        p = make_planner(name)
        assert isinstance(p, cls) and p.name == name and p.needs_observation is False
    with pytest.raises(Rad2InputError, match="unknown planner 'teleport'") as e:
        make_planner("teleport")
    assert e.value.field == "planner"
    assert "log_replay" in str(e.value)  # names the choices
