import numpy as np

from rad2cli.sim.dynamics import VehicleParams, rollout
from rad2cli.sim.ilqr import ILQRConfig, _cost, reference_from_waypoints, track

P = VehicleParams()
H = 40


def _expert():
    """Known bicycle rollouts at ~10 m/s: a lane change, a curve, a lane change while
    speeding up then braking. Returns state0 (3, 4), states (3, H+1, 4)."""
    t = np.arange(H) * P.dt_s
    lane_change = 0.04 * np.sin(2 * np.pi * t / 4.0)
    u = np.zeros((3, H, 2))
    u[0, :, 1] = lane_change
    u[1, :, 1] = 0.12
    u[2, :, 0] = np.where(t < 2.0, 1.0, -1.5)
    u[2, :, 1] = 0.5 * lane_change
    s0 = np.array([[0.0, 0.0, 0.0, 10.0], [5.0, 3.0, 0.5, 10.0], [0.0, 0.0, 1.0, 9.0]])
    return s0, rollout(s0, u, P)


def _rms(a, b):
    return np.sqrt(((a[..., :2] - b[..., :2]) ** 2).sum(-1).mean(-1))


def test_tracks_smooth_trajectories_from_waypoints():
    s0, X = _expert()
    ref = reference_from_waypoints(s0, X[:, 5::5, :2])  # 8 waypoints at 0.5 s
    assert ref.shape == (3, H, 4)
    U = track(s0, ref, P)
    assert U.shape == (3, H, 2)
    rms = _rms(rollout(s0, U, P)[:, 1:], X[:, 1:])
    assert (rms < 0.3).all(), rms


def test_iterations_fix_a_bad_start():
    s0, X = _expert()
    ref = reference_from_waypoints(s0, X[:, 5::5, :2])
    start = s0 + [0.0, 1.0, 0.0, -2.0]  # 1 m to the side and 2 m/s slow
    zeros = np.zeros((3, H, 2))
    cfg = ILQRConfig()
    costs, rms = [], []
    for it in (0, cfg.iterations):
        U = track(start, ref, P, ILQRConfig(iterations=it), init_controls=zeros)
        Xs = rollout(start, U, P)
        costs.append(_cost(Xs, U, ref, np.zeros((3, 2)), np.zeros(3), cfg))
        rms.append(_rms(Xs[:, 1:], ref))
    assert (costs[1] < 0.1 * costs[0]).all()
    assert (rms[1] < 0.5).all(), rms[1]
    # the last second is back on the reference
    assert (np.abs(Xs[:, -10:, :2] - ref[:, -10:, :2]).max((1, 2)) < 0.3).all()


def test_infeasible_reference_respects_limits_and_brakes_straight():
    s0 = np.array([[0.0, 0.0, 0.0, 20.0], [0.0, 0.0, 0.0, 10.0]])
    wp = np.zeros((2, 8, 2))
    wp[0, :, 0] = 1.0  # stop within 1 m from 20 m/s: impossible
    wp[1, :, 1] = np.linspace(5, 40, 8)  # instant 90° turn at 10 m/s
    U = track(s0, reference_from_waypoints(s0, wp), P)
    assert (U[..., 0] >= -P.max_decel_mps2 - 1e-12).all() and (U[..., 0] <= P.max_accel_mps2 + 1e-12).all()
    assert (np.abs(U[..., 1]) <= P.max_steer_rad + 1e-12).all()
    X = rollout(s0, U, P)
    # hardest braking, no swerving, no turning around
    np.testing.assert_allclose(X[0, -1, 0], 20.0**2 / (2 * P.max_decel_mps2), atol=0.05)
    assert np.abs(X[0, :, 1]).max() < 0.05 and np.abs(X[0, :, 2]).max() < 0.02
    assert X[1, -1, 1] > 30.0  # it does make the turn


def test_steer_rate_limit_respected():
    p = VehicleParams(max_steer_rate_radps=0.5)
    s0 = np.array([[0.0, 0.0, 0.0, 10.0]])
    t = 0.5 * np.arange(1, 9)
    wp = np.stack([10 * t, 3.5 * np.clip(t / 3, 0, 1)], -1)[None]
    U = track(s0, reference_from_waypoints(s0, wp), p, prev_control=np.array([[0.0, 0.1]]))
    steer = np.concatenate([[0.1], U[0, :, 1]])
    assert np.abs(np.diff(steer)).max() <= 0.05 + 1e-12


def test_batched_equals_per_item():
    s0, X = _expert()
    ref = reference_from_waypoints(s0, X[:, 5::5, :2])
    start = s0 + [0.0, 0.5, 0.05, -1.0]
    U = track(start, ref, P)
    for i in range(3):
        np.testing.assert_allclose(track(start[i : i + 1], ref[i : i + 1], P)[0], U[i], atol=1e-10)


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
