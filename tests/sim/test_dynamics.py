import numpy as np
import pytest

from rad2cli.sim.dynamics import VehicleParams, clip_controls, jacobians, rollout, step

P = VehicleParams()


def test_straight_constant_accel_is_exact():
    s0 = np.array([[1.0, 2.0, 0.0, 5.0], [0.0, 0.0, np.pi / 2, 0.0]])
    H = 30
    u = np.zeros((2, H, 2))
    u[..., 0] = [[2.0], [1.5]]
    X = rollout(s0, u, P)
    t = P.dt_s * np.arange(H + 1)
    np.testing.assert_allclose(X[0, :, 0], 1.0 + 5.0 * t + 0.5 * 2.0 * t**2, atol=1e-9)
    np.testing.assert_allclose(X[0, :, 1], 2.0, atol=1e-12)
    np.testing.assert_allclose(X[0, :, 3], 5.0 + 2.0 * t, atol=1e-9)
    np.testing.assert_allclose(X[1, :, 1], 0.5 * 1.5 * t**2, atol=1e-9)
    np.testing.assert_allclose(X[1, :, 0], 0.0, atol=1e-9)


def test_constant_steering_follows_circle():
    delta, v = 0.3, 8.0
    s0 = np.array([[0.0, 0.0, 0.4, v]])
    u = np.tile([0.0, delta], (1, 50, 1))
    X = rollout(s0, u, P)[0]
    R = P.wheelbase_m / np.tan(delta)
    centre = np.array([-R * np.sin(0.4), R * np.cos(0.4)])
    np.testing.assert_allclose(np.linalg.norm(X[:, :2] - centre, axis=-1), R, atol=1e-9)
    # heading grows by arc length / R
    np.testing.assert_allclose(X[:, 2], 0.4 + v * P.dt_s * np.arange(51) / R, atol=1e-9)


def test_braking_stops_exactly_and_never_reverses():
    s0 = np.array([[0.0, 0.0, 0.0, 10.0]])
    u = np.tile([-100.0, 0.0], (1, 40, 1))  # clipped to max_decel
    X = rollout(s0, u, P)[0]
    assert (X[:, 3] >= 0).all()
    np.testing.assert_allclose(X[-1, 0], 10.0**2 / (2 * P.max_decel_mps2), atol=1e-9)
    assert np.all(np.diff(X[:, 0]) >= -1e-12)
    np.testing.assert_allclose(X[13:, 0], X[-1, 0])  # stopped after 1.25 s


def test_limits_are_clipped():
    s = np.array([[0.0, 0.0, 0.0, 39.9], [0.0, 0.0, 0.0, 10.0]])
    nxt = step(s, np.array([[50.0, 0.0], [0.0, 5.0]]), P)
    assert nxt[0, 3] == pytest.approx(40.0)  # speed cap
    ref = step(s[1:], np.array([[0.0, P.max_steer_rad]]), P)
    np.testing.assert_allclose(nxt[1], ref[0])
    u = clip_controls(np.array([[10.0, -3.0], [-20.0, 0.1]]), P)
    np.testing.assert_allclose(u, [[P.max_accel_mps2, -P.max_steer_rad], [-P.max_decel_mps2, 0.1]])


def test_steer_rate_limit_along_sequence():
    p = VehicleParams(max_steer_rate_radps=0.5)
    u = np.zeros((1, 5, 2))
    u[0, :, 1] = 0.6
    c = clip_controls(u, p, prev_steer=np.array([0.0]))
    np.testing.assert_allclose(c[0, :, 1], [0.05, 0.1, 0.15, 0.2, 0.25])


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    x = np.stack([rng.normal(size=6), rng.normal(size=6), rng.normal(size=6), [0.3, 5, 12, 20, 39.9, 2.0]], -1)
    u = np.stack([[-6.0, 1.0, -2.0, 2.5, 2.0, 0.0], rng.uniform(-0.5, 0.5, 6)], -1)
    A, B = jacobians(x, u, P)
    eps = 1e-6
    for i in range(4):
        e = np.zeros(4)
        e[i] = eps
        num = (step(x + e, u, P) - step(x - e, u, P)) / (2 * eps)
        np.testing.assert_allclose(A[..., i], num, atol=1e-6)
    for i in range(2):
        e = np.zeros(2)
        e[i] = eps
        num = (step(x, u + e, P) - step(x, u - e, P)) / (2 * eps)
        np.testing.assert_allclose(B[..., i], num, atol=1e-6)
