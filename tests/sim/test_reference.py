"""The tracker's reference: planned waypoints densified into (x, y, yaw, v) at 10 Hz."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.sim.reference import reference_from_waypoints


def test_reference_constant_velocity_and_stationary():
    s0 = np.array([[1.0, 2.0, np.pi / 4, 10.0], [0.0, 0.0, 0.3, 0.0]])
    t = 0.5 * np.arange(1, 9)
    d = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)])
    wp = np.stack([s0[0, :2] + 10.0 * t[:, None] * d, np.zeros((8, 2))])
    ref = reference_from_waypoints(s0, wp)
    tt = 0.1 * np.arange(1, 41)
    np.testing.assert_allclose(ref[0, :, :2], s0[0, :2] + 10.0 * tt[:, None] * d, atol=1e-9)
    np.testing.assert_allclose(ref[0, :, 2], np.pi / 4, atol=1e-9)
    np.testing.assert_allclose(ref[0, :, 3], 10.0, atol=1e-9)
    # stationary plan: hold the current yaw, zero speed
    np.testing.assert_allclose(ref[1, :, 2], 0.3)
    np.testing.assert_allclose(ref[1, :, 3], 0.0, atol=1e-12)


def test_reference_passes_through_the_waypoints_at_their_times():
    """Knots at 0.5 s are steps 5, 10, ... at 10 Hz: the spline passes through them exactly;
    the first state starts along the current velocity."""
    rng = np.random.default_rng(0)
    s0 = np.array([[3.0, -2.0, 0.4, 8.0], [0.0, 0.0, -1.0, 12.0]])
    d = np.stack([np.cos(s0[:, 2]), np.sin(s0[:, 2])], -1)
    wp = s0[:, None, :2] + np.cumsum(4.0 * d[:, None] + rng.normal(0, 0.3, (2, 8, 2)), 1)
    ref = reference_from_waypoints(s0, wp)
    assert ref.shape == (2, 40, 4)
    np.testing.assert_allclose(ref[:, 4::5, :2], wp, atol=1e-9)
    assert np.all(np.abs(np.diff(ref[..., 2], axis=1)) < 0.5)  # a smooth heading, no jumps
    step0 = ref[:, 0, :2] - s0[:, :2]
    cos = (step0 * d).sum(-1) / np.linalg.norm(step0, axis=-1)
    assert (cos > 0.99).all()


def test_a_stopping_plan_does_not_overshoot_and_holds_after_its_last_waypoint():
    """Waypoints braking to a stop at x = 10 m: x never passes 10 or goes back, speed falls
    to 0; steps after the last waypoint (4 s) hold it at zero speed."""
    s0 = np.array([[0.0, 0.0, 0.0, 6.0]])
    x = np.array([2.8, 5.2, 7.2, 8.7, 9.6, 10.0, 10.0, 10.0])
    wp = np.stack([x, np.zeros(8)], -1)[None]
    ref = reference_from_waypoints(s0, wp, horizon_steps=50)
    assert ref.shape == (1, 50, 4)
    assert (np.diff(ref[0, :, 0]) >= -1e-12).all() and ref[0, :, 0].max() <= 10.0 + 1e-9
    np.testing.assert_allclose(ref[0, 40:], [[10.0, 0.0, 0.0, 0.0]] * 10, atol=1e-12)
    np.testing.assert_allclose(ref[0, :, 1:3], 0.0, atol=1e-12)
    assert ref[0, 0, 3] == pytest.approx(6.0, abs=0.6) and ref[0, 30, 3] == pytest.approx(0.0, abs=1e-9)


def test_a_plan_turning_back_is_a_stop():
    """A waypoint behind the ego (the vehicle never reverses): where the spline's direction
    turns by more than 90° the yaw is held and the speed is 0."""
    s0 = np.array([[0.0, 0.0, 0.0, 2.0]])
    wp = np.array([[[1.0, 0.0], [0.5, 0.0], [-1.0, 0.0], [-2.0, 0.0]]])
    ref = reference_from_waypoints(s0, wp, horizon_steps=20)
    back = np.diff(np.concatenate([[0.0], ref[0, :, 0]])) < -1e-9  # steps moving backwards
    assert back.any() and (ref[0, back, 3] == 0).all() and (ref[0, :, 2] == 0).all()
