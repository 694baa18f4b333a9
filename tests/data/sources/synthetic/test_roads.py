"""Frenet road geometry (``synthetic/roads``): clothoid-ramped curvature profiles, the
reference curve integrated from them (a half circle closes where it should), lane offsets and
which lane changes they allow, Frenet → world, and the speed a driver anticipates for a curve."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.data.sources.synthetic.roads import (
    DS_M,
    anticipated_speed,
    curvature_profile,
    integrate_curve,
    make_road,
    neighbour_masks,
    straight_lanes,
)


def test_curvature_profile_ramps_holds_and_ramps_back():
    s, k = curvature_profile(100.0, [(10.0, 10.0, 20.0, 0.02)])
    assert s[0] == 0.0 and s[-1] == 100.0 and np.allclose(np.diff(s), DS_M)
    at = lambda v: k[round(v / DS_M)]
    assert at(5.0) == 0.0 and at(15.0) == pytest.approx(0.01) and at(20.0) == pytest.approx(0.02)
    assert at(40.0) == pytest.approx(0.02) and at(45.0) == pytest.approx(0.01) and at(50.0) == 0.0 and at(90.0) == 0.0
    _, two = curvature_profile(100.0, [(0.0, 10.0, 0.0, 0.01), (50.0, 10.0, 0.0, -0.01)])
    assert two.max() == pytest.approx(0.01) and two.min() == pytest.approx(-0.01)


def test_a_constant_curvature_half_circle_closes():
    r = 50.0
    s = np.arange(0.0, np.pi * r + 1e-9, np.pi * r / 2000)
    x, y, h = integrate_curve(s, np.full(s.size, 1 / r), 3.0, 4.0, 0.0)
    assert (x[0], y[0], h[0]) == (3.0, 4.0, 0.0)
    assert x[-1] == pytest.approx(3.0, abs=1e-3) and y[-1] == pytest.approx(4.0 + 2 * r, abs=1e-3)
    assert h[-1] == pytest.approx(np.pi)
    np.testing.assert_allclose(np.hypot(x - 3.0, y - 4.0 - r), r, atol=1e-3)  # round all the way


def test_straight_lanes_offsets_directions_and_masks():
    lane_d, lane_dir, left, right = straight_lanes(5, 2, 1, 3.5)
    assert lane_d[:, 0].tolist() == [-5.25, -1.75, 1.75] and lane_dir.tolist() == [1, 1, -1]
    assert left[:, 0].tolist() == [True, False, False]  # 0 → 1 only: lane 2 runs the other way
    assert right[:, 0].tolist() == [False, True, False]


def test_neighbour_masks_need_a_lane_width_apart():
    lane_d = np.array([[-7.0, -7.0, np.nan, -3.5], [0.0, -3.5, -3.5, 0.0]])  # a ramp that joins, gaps, parts
    left, right = neighbour_masks(lane_d, np.array([1, 1]), 3.5)
    assert left[0].tolist() == [False, True, False, True] and right[1].tolist() == left[0].tolist()
    assert not left[1].any() and not right[0].any()


def _straight(heading=0.0, length=100.0, curves=()):
    s, k = curvature_profile(length, list(curves))
    lanes = straight_lanes(s.size, 1, 1, 3.5)
    return make_road(s, k, (10.0, -5.0, heading), *lanes, 3.5, 13.9)


def test_road_to_world_heading_and_index():
    road = _straight(heading=np.pi / 2)  # pointing +y from (10, -5)
    assert road.length_m == 100.0 and road.num_lanes == 2
    x, y = road.to_world(np.array([0.0, 20.0]), np.array([0.0, 2.0]))  # d is to the left: -x
    np.testing.assert_allclose(x, [10.0, 8.0], atol=1e-12)
    np.testing.assert_allclose(y, [-5.0, 15.0], atol=1e-12)
    assert road.heading_at(np.array(50.0)) == pytest.approx(np.pi / 2)
    assert road.index(np.array([-3.0, 0.26, 49.9, 500.0])).tolist() == [0, 1, 100, 200]


def test_anticipated_speed_brakes_ahead_of_a_curve():
    road = _straight(length=300.0, curves=[(150.0, 1.0, 100.0, 1 / 50.0)])  # an r = 50 m arc from 151 m
    a_lat, b = 2.0, 1.0
    fwd = anticipated_speed(road, +1, a_lat, b)
    i = lambda s: round(s / DS_M)
    assert fwd[i(200.0)] == pytest.approx(np.sqrt(a_lat * 50.0))  # 10 m/s in the curve
    # 50 m before it: the speed from which braking at b reaches 10 m/s at the curve (~√(100 + 2·1·51))
    assert fwd[i(100.0)] == pytest.approx(np.sqrt(100.0 + 2 * b * 51.0), rel=0.02)
    assert fwd[i(10.0)] == pytest.approx(np.sqrt(100.0 + 2 * b * 141.0), rel=0.01)
    assert fwd[i(299.0)] == pytest.approx(60.0)  # past the curve, nothing to anticipate (the 60 m/s cap)
    onc = anticipated_speed(road, -1, a_lat, b)  # driving toward -s: the curve is ahead of s < 150 no more
    assert onc[i(10.0)] == pytest.approx(60.0) and onc[i(299.0)] == pytest.approx(np.sqrt(100.0 + 2 * b * 47.0),
                                                                                    rel=0.02)
