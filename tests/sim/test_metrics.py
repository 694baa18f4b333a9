import numpy as np
import pytest

from rad2cli.sim.metrics import (
    CLOSED_LOOP_METRICS,
    METRICS,
    OPEN_LOOP_METRICS,
    clip_outcomes,
    closed_loop_metrics,
    displacement_errors,
    open_loop_collisions,
    open_loop_metrics,
    path_headings,
    progress_ratio,
    project_to_route,
    static_agents,
)
from rad2cli.sim.types import AGENT_KINDS


def test_project_to_route_with_padding():
    # L-shaped route: 10 m along +x then 10 m along +y, padded by repeating the end
    route = np.array([[[0, 0], [10, 0], [10, 10], [10, 10], [10, 10]]], float)
    arc, dist = project_to_route(np.array([[[3.0, 1.0], [11.0, 4.0], [10.0, 12.0]]]), route)
    np.testing.assert_allclose(arc, [[3.0, 14.0, 20.0]])
    np.testing.assert_allclose(dist, [[1.0, 1.0, 2.0]])


def test_progress_ratio_rules():
    rho = progress_ratio(np.array([30.0, 15.0, 0.5, 3.0, -2.0]), np.array([30.0, 30.0, 0.2, 0.2, 10.0]))
    # a waiting expert (< 2 m): rho = 1 + (ego - expert) / 2 m
    np.testing.assert_allclose(rho, [1.0, 0.5, 1.15, 2.4, -0.2])


def test_progress_ratio_is_continuous_at_the_waiting_threshold():
    ego = np.array([0.0, 1.0, 2.0, 7.0])
    below = progress_ratio(ego, np.full(4, 2.0 - 1e-9))
    at = progress_ratio(ego, np.full(4, 2.0))
    np.testing.assert_allclose(below, at, atol=1e-8)
    np.testing.assert_allclose(at, ego / 2.0)


def test_stationary_expert_keeps_r_eff_bounded():
    from rad2cli.sim.rewards import r_eff

    # the expert waits (0.5 m) and the ego moves 10 m: old rule rho = 10 -> r_eff = -7.9
    rho = progress_ratio(np.array([10.0, 0.5, 0.0]), np.array([0.5, 0.5, 0.5]))
    np.testing.assert_allclose(rho, [5.75, 1.0, 0.75])
    re = r_eff(rho)
    np.testing.assert_allclose(re, [0.1, 0.95, 0.7])
    assert re.min() >= -0.05 and re.max() <= 1.0


def test_closed_loop_aggregation():
    # 4 clips × 3 steps
    ttc = np.array([[3.0, 2.5, 3.0], [3.0, 1.5, 0.9], [3.0, 3.0, 3.0], [2.0, 3.0, 3.0]])
    col = np.array([[0, 0, 0], [0, 0, 1], [0, 0, 0], [0, 0, 0]], bool)
    fault = np.zeros_like(col)
    off = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 1, 0]], bool)
    mask = np.array([[1, 1, 1], [1, 1, 1], [1, 1, 1], [1, 1, 1]], bool)
    rho = np.array([1.2, 0.3, 0.95, 1.0])
    out = clip_outcomes(ttc, col, fault, off, rho, mask)
    np.testing.assert_allclose(out["min_ttc"], [2.5, 0.0, 3.0, 2.0])
    m = closed_loop_metrics(out)
    assert set(m) == {x.name for x in CLOSED_LOOP_METRICS}
    assert m["CR"] == 0.25 and m["AF-CR"] == 0.0 and m["OR"] == 0.25
    assert m["Safety@1"] == 0.75
    assert m["Safety@2"] == 0.5  # a min TTC of exactly 2.0 s is not above 2 s
    assert m["EP-Mean"] == pytest.approx((1.2 + 0.3 + 0.95 + 1.0) / 4)  # unclipped: rho may exceed 1
    assert m["EP-Mean-clip"] == pytest.approx((1.0 + 0.3 + 0.95 + 1.0) / 4)
    assert m["EP@1.0"] == 0.5 and m["EP@0.9"] == 0.75


def test_masked_steps_are_ignored():
    out = clip_outcomes(np.array([[3.0, 0.2]]), np.array([[False, True]]), np.array([[False, True]]),
                        np.array([[False, True]]), np.array([1.0]), np.array([[True, False]]))
    assert out["min_ttc"][0] == 3.0 and not out["collided"][0] and not out["at_fault"][0] and not out["off_road"][0]


def test_displacement_errors_with_mask():
    gt = np.zeros((2, 4, 2))
    pred = np.zeros((2, 4, 2))
    pred[0, :, 0] = [1.0, 2.0, 3.0, 4.0]
    pred[1, :, 1] = [0.0, 3.0, 6.0, 100.0]
    valid = np.array([[1, 1, 1, 1], [1, 1, 1, 0]], bool)
    ade, fde = displacement_errors(pred, gt, valid)
    np.testing.assert_allclose(ade, [2.5, 3.0])
    np.testing.assert_allclose(fde, [4.0, 6.0])
    ade, fde = displacement_errors(pred[:1], gt[:1], np.zeros((1, 4), bool))
    assert np.isnan(ade[0]) and np.isnan(fde[0])


def test_path_headings_hold_when_stationary():
    traj = np.array([[[1.0, 0.0], [1.0, 1.0], [1.0, 1.0], [0.0, 1.0]]])
    np.testing.assert_allclose(path_headings(traj), [[0.0, np.pi / 2, np.pi / 2, -np.pi]], atol=1e-12)


def test_open_loop_collisions_dynamic_and_static():
    Tp = 4
    pred = np.zeros((3, Tp, 2))
    pred[..., 0] = 5.0 * np.arange(1, Tp + 1)  # straight ahead, 5 m per step
    t = np.arange(1, Tp + 1)
    # agent 0: oncoming car in our lane, met at the last step (x=20); agent 1: parked vehicle at x=20
    car = np.stack([40.0 - 5.0 * t, np.zeros(Tp), np.full(Tp, np.pi), np.full(Tp, 4.5), np.full(Tp, 2.0)], -1)
    parked = np.stack([np.full(Tp, 20.0), np.zeros(Tp), np.zeros(Tp), np.full(Tp, 4.5), np.full(Tp, 2.0)], -1)
    far = parked + [0.0, 10.0, 0.0, 0.0, 0.0]
    boxes = np.stack([np.stack([car, far]), np.stack([far, parked]), np.stack([car, parked])])  # (3, 2, Tp, 5)
    valid = np.ones((3, 2, Tp), bool)
    speed = np.stack([np.full(Tp, 5.0), np.zeros(Tp)])
    kind = np.array([AGENT_KINDS.index("vehicle")] * 2)
    static = static_agents(np.tile(kind, (3, 1)), np.tile(speed, (3, 1, 1)), valid)
    np.testing.assert_array_equal(static[0], [False, True])
    # sample 1's agent 0 is "far", a static copy; pick per-sample static flags accordingly
    static = np.array([[False, True], [True, True], [False, True]])
    col = open_loop_collisions(pred, np.array([[4.5, 2.0]] * 3), boxes, valid, static)
    np.testing.assert_array_equal(col["CR"], [True, True, True])
    # sample 2 meets the oncoming car and the parked one at the same (last) waypoint: one
    # collision, counted as dynamic
    np.testing.assert_array_equal(col["DCR"], [True, False, True])
    np.testing.assert_array_equal(col["SCR"], [False, True, False])
    m = open_loop_metrics(np.array([1.0, 2.0, np.nan]), np.array([2.0, 4.0, 6.0]), col)
    assert set(m) == {x.name for x in OPEN_LOOP_METRICS}
    assert m["ADE"] == 1.5 and m["FDE"] == 4.0 and m["CR"] == 1.0
    assert m["DCR"] + m["SCR"] == m["CR"]
    # an invalid agent never collides
    col = open_loop_collisions(pred, np.array([[4.5, 2.0]] * 3), boxes, np.zeros_like(valid), static)
    assert not col["CR"].any()


def test_static_kind_and_metric_table():
    kind = np.array([[AGENT_KINDS.index("static"), AGENT_KINDS.index("pedestrian")]])
    speed = np.array([[[3.0, 3.0], [0.05, 0.5]]])
    np.testing.assert_array_equal(static_agents(kind, speed, np.ones((1, 2, 2), bool)), [[True, False]])
    # a slow step that is invalid does not count
    np.testing.assert_array_equal(static_agents(kind, speed, np.array([[[1, 1], [1, 0]]], bool)), [[True, True]])
    assert not METRICS["CR"].higher_is_better and METRICS["EP-Mean"].higher_is_better


def test_windowed_projection_matches_exact():
    from rad2cli.geometry import project_to_polylines

    rng = np.random.default_rng(0)
    t = np.linspace(0, 3 * np.pi, 300)
    line = np.stack([30 * t, 20 * np.sin(t)], -1)[None]  # a long wavy route
    pts = line[:, rng.integers(0, 300, 50)] + rng.normal(0, 2.0, (1, 50, 2))
    exact = project_to_polylines(pts, line)
    fast = project_to_polylines(pts, line, window=3)
    np.testing.assert_allclose(fast[0], exact[0], atol=1e-9)
    np.testing.assert_allclose(fast[1], exact[1], atol=1e-9)
    # left of the direction of travel is positive
    arc, lat = project_to_polylines(np.array([[[5.0, 1.0], [5.0, -2.0]]]), np.array([[[0.0, 0.0], [10.0, 0.0]]]))
    np.testing.assert_allclose(arc, [[5.0, 5.0]]) and np.testing.assert_allclose(lat, [[1.0, -2.0]])


def test_open_loop_counts_each_sample_once_by_its_first_collision():
    Tp = 4
    pred = np.zeros((2, Tp, 2))
    pred[..., 0] = 5.0 * np.arange(1, Tp + 1)
    box = lambda x, y=0.0: np.stack([np.full(Tp, x), np.full(Tp, y), np.zeros(Tp), np.full(Tp, 4.5), np.full(Tp, 2.0)], -1)  # noqa: E731
    # sample 0: a static box at x=10 (met at waypoint 2), a dynamic one at x=20 (waypoint 4)
    # sample 1: the reverse order; both samples collide with both agents
    boxes = np.stack([np.stack([box(10.0), box(20.0)]), np.stack([box(20.0), box(10.0)])])
    valid = np.ones((2, 2, Tp), bool)
    static = np.array([[True, False], [True, False]])
    col = open_loop_collisions(pred, np.array([[4.5, 2.0]] * 2), boxes, valid, static)
    np.testing.assert_array_equal(col["CR"], [True, True])
    np.testing.assert_array_equal(col["SCR"], [True, False])  # first hit static in sample 0
    np.testing.assert_array_equal(col["DCR"], [False, True])
    m = open_loop_metrics(np.zeros(2), np.zeros(2), col)
    assert m["CR"] == m["DCR"] + m["SCR"] == 1.0
