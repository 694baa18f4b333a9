"""The compiled iLQR pieces against their numpy definitions (the bicycle step, its
Jacobians, the cost) and the sequential yaw hold of the tracker's reference."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.sim import ilqr_kernel
from rad2cli.sim.dynamics import VehicleParams, advance, jacobians
from rad2cli.sim.ilqr import ILQRConfig, _cost
from rad2cli.sim.reference import reference_from_waypoints

P = VehicleParams()


def _hold_yaw_numpy(heading, speed, yaw0, stationary):
    """The yaw hold as a numpy loop over the horizon, vectorised over B (the definition)."""
    from rad2cli.geometry import wrap_angle

    yaw, prev = np.empty_like(heading), yaw0.copy()
    for k in range(heading.shape[1]):
        turn = wrap_angle(heading[:, k] - prev)
        hold = (speed[:, k] < stationary) | (np.abs(turn) > 0.5 * np.pi)
        speed[:, k] = np.where(np.abs(turn) > 0.5 * np.pi, 0.0, speed[:, k])
        prev = np.where(hold, prev, prev + turn)  # continuous (unwrapped) yaw
        yaw[:, k] = prev
    return yaw


def test_reference_compiled_yaw_hold_equals_the_numpy_loop(monkeypatch):
    """Stops, standstills, reversals and wrap-arounds: the compiled hold gives the numpy
    loop's reference bit for bit (and both stop where the plan turns back)."""


    rng = np.random.default_rng(5)
    B = 300
    s0 = np.stack([rng.normal(0, 5, B), rng.normal(0, 5, B), rng.uniform(-4, 4, B), rng.uniform(0, 15, B)], -1)
    s0[:40, 3] = 0.0
    wp = s0[:, None, :2] + np.cumsum(rng.normal(0, 2, (B, 10, 2)), 1)
    wp[:30] = s0[:30, None, :2]  # stationary plans
    compiled = reference_from_waypoints(s0, wp)
    monkeypatch.setattr(ilqr_kernel, "hold_yaw", _hold_yaw_numpy)
    numpy_loop = reference_from_waypoints(s0, wp)
    assert np.array_equal(compiled, numpy_loop)
    assert (compiled[..., 3] == 0).mean() > 0.2 and np.abs(compiled[..., 2]).max() > np.pi  # unwrapped


def test_hold_yaw_by_hand():
    """Yaw follows the heading (unwrapped) while moving; holds below the stationary speed;
    a turn of more than 90° is a stop: yaw held and the speed zeroed in place."""
    heading = np.array([[0.1, 0.2, 0.2 + np.pi, 0.3, 1.5, 2.7, -3.0, 0.0]])
    speed = np.array([[5.0, 0.1, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]])
    yaw = ilqr_kernel.hold_yaw(heading, speed, np.array([0.0]), 0.3)
    # 0.1; held (slow); held (turned back, speed -> 0); 0.3; 1.5; 2.7; −3.0 is 0.58 rad on from
    # 2.7 across ±π: unwrapped to 2π − 3; then 0.0 is a turn back (−3.28): held, speed 0
    want = [0.1, 0.1, 0.1, 0.3, 1.5, 2.7, 2 * np.pi - 3.0, 2 * np.pi - 3.0]
    np.testing.assert_allclose(yaw[0], want, atol=1e-12)
    assert speed[0].tolist() == [5.0, 0.1, 0.0, 5.0, 5.0, 5.0, 5.0, 0.0]


def _random_states_controls(n, seed):
    rng = np.random.default_rng(seed)
    x = np.stack([rng.uniform(-50, 50, n), rng.uniform(-50, 50, n), rng.uniform(-4, 4, n), rng.uniform(0, 20, n)], -1)
    x[: n // 8, 3] = rng.uniform(0, 0.3, n // 8)  # about to stop under braking
    x[n // 8: n // 4, 3] = P.max_speed_mps - rng.uniform(0, 0.1, n // 8)  # at the cap
    u = np.stack([rng.uniform(-P.max_decel_mps2, P.max_accel_mps2, n), rng.uniform(-P.max_steer_rad, P.max_steer_rad, n)],
                 -1)
    u[: n // 8, 0] = -P.max_decel_mps2
    u[n // 8: n // 4, 0] = P.max_accel_mps2
    u[-4:, 1] = 0.0  # straight: the chord factor's h = 0 branch
    return x, u


def _veh(p=P):
    return np.array([p.dt_s, 1.0 / p.wheelbase_m, p.max_speed_mps, p.max_accel_mps2, -p.max_decel_mps2,
                     p.max_steer_rad, p.wheelbase_m])


def test_step_and_jacobians_equal_the_dynamics_module():
    """Stops within the step, the speed cap, straight and turning: the scalar step and its
    Jacobians give dynamics.advance's and dynamics.jacobians' numbers."""
    x, u = _random_states_controls(200, seed=0)
    want = advance(x, u[:, 0], u[:, 1], P, full=False)
    A_want, B_want = jacobians(x, u, P)
    veh = _veh()
    A, Bm = np.empty((4, 4)), np.empty((4, 2))
    for i in range(len(x)):
        got = ilqr_kernel._advance(*x[i], u[i, 0], u[i, 1], P.dt_s, 1.0 / P.wheelbase_m, P.max_speed_mps)
        np.testing.assert_allclose(got, want[i, :4], rtol=1e-12, atol=1e-12, err_msg=str(i))
        ilqr_kernel._jacobians(x[i], u[i], veh, A, Bm)
        np.testing.assert_allclose(A, A_want[i], rtol=1e-9, atol=1e-12, err_msg=str(i))
        np.testing.assert_allclose(Bm, B_want[i], rtol=1e-9, atol=1e-12, err_msg=str(i))
    assert (want[: 25, 3] == 0).all() and (want[25:50, 3] == P.max_speed_mps).all()  # both clamps exercised


@pytest.mark.parametrize("has_prev", [0.0, 1.0])
def test_cost_equals_the_numpy_cost(has_prev):
    """One candidate Z (H+1, 6) = states and the controls that led to them: the kernel's
    cost is ilqr._cost of the same trajectory (pseudo-Huber longitudinal, quadratic lateral,
    heading, speed, controls, rates, the terminal weight and the rate from prev_u)."""
    rng = np.random.default_rng(1)
    H = 40
    cfg = ILQRConfig()
    w = np.array([cfg.w_lon, cfg.lon_huber_m, cfg.w_lat, cfg.w_yaw, cfg.w_speed, cfg.w_accel, cfg.w_steer,
                  cfg.w_accel_rate, cfg.w_steer_rate, cfg.terminal_scale])
    for _ in range(5):
        X = np.cumsum(rng.normal(0, [1.0, 1.0, 0.1, 0.5], (H + 1, 4)), 0)
        X[:, 2] += rng.uniform(-10, 10)  # wrapped heading errors
        U = rng.normal(0, [1.0, 0.1], (H, 2))
        ref = X[1:] + rng.normal(0, [3.0, 1.0, 0.5, 1.0], (H, 4))
        prev = rng.normal(0, [1.0, 0.1])
        Z = np.zeros((H + 1, 6))
        Z[:, :4], Z[1:, 4:] = X, U
        got = ilqr_kernel._cost(Z, ref, np.cos(ref[:, 2]), np.sin(ref[:, 2]), w, prev, has_prev)
        want = _cost(X, U, ref, prev, has_prev, cfg)
        assert got == pytest.approx(float(want), rel=1e-10)
