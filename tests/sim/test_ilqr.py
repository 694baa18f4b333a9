import numpy as np
import pytest

from rad2cli.sim.dynamics import VehicleParams, rollout
from rad2cli.sim.ilqr import ILQRConfig, _cost, shift_controls, track
from rad2cli.sim.reference import reference_from_waypoints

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


# -- the fast path against the previous implementation (tests/sim/ilqr_reference.py) --------

def _random_cases(B, seed, params=P):
    """Smooth random expert rollouts at 3-15 m/s (8 waypoints at 0.5 s) and perturbed starts."""
    rng = np.random.default_rng(seed)
    t = np.arange(H) * params.dt_s
    u = np.zeros((B, H, 2))
    u[..., 0] = rng.uniform(-2.0, 1.5, (B, 1))
    u[..., 1] = rng.uniform(-0.15, 0.15, (B, 1)) * np.sin(2 * np.pi * t / rng.uniform(3, 8, (B, 1)))
    s0 = np.stack([rng.uniform(-50, 50, B), rng.uniform(-50, 50, B), rng.uniform(-np.pi, np.pi, B),
                   rng.uniform(3, 15, B)], -1)
    X = rollout(s0, u, params)
    start = s0 + np.stack([np.zeros(B), rng.normal(0, 0.5, B), rng.normal(0, 0.05, B), rng.normal(0, 1.0, B)], -1)
    start[:, 3] = np.maximum(start[:, 3], 0.0)
    return start, reference_from_waypoints(s0, X[:, 5::5, :2]), rng.normal(0, 0.05, (B, 2))


def _backend(name):
    if name == "numba":
        pytest.importorskip("numba", reason="numba not installed: the compiled iLQR path is not used")
    return name


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("steer_rate", [None, 0.5])
@pytest.mark.parametrize("with_prev", [False, True])
def test_fast_path_matches_reference_implementation(backend, steer_rate, with_prev):
    from ilqr_reference import track_reference

    p = VehicleParams(max_steer_rate_radps=steer_rate)
    start, ref, prev = _random_cases(24, seed=3, params=p)
    prev = prev if with_prev else None
    cfg = ILQRConfig(rtol=0.0, backend=_backend(backend))  # all iterations, as the reference
    U = track(start, ref, p, cfg, prev_control=prev)
    U_ref = track_reference(start, ref, p, cfg, prev_control=prev)
    np.testing.assert_allclose(U, U_ref, atol=1e-6)
    prev_steer = None if prev is None else prev[:, 1]
    np.testing.assert_allclose(rollout(start, U, p, prev_steer)[..., :2], rollout(start, U_ref, p, prev_steer)[..., :2],
                               atol=1e-6)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_early_stop_is_converged(backend):
    """Stopping at rtol leaves the result where running every iteration would put it (to 0.1 mm)."""
    start, ref, prev = _random_cases(32, seed=5)
    full = track(start, ref, P, ILQRConfig(rtol=0.0, backend=_backend(backend)), prev_control=prev)
    early = track(start, ref, P, ILQRConfig(backend=backend), prev_control=prev)  # backend checked above
    assert ILQRConfig().rtol > 0
    np.testing.assert_allclose(rollout(start, early, P)[..., :2], rollout(start, full, P)[..., :2], atol=1e-4)


def test_shift_controls():
    U = np.arange(2 * 5 * 2, dtype=float).reshape(2, 5, 2)
    S = shift_controls(U, np.array([2, 0]))
    np.testing.assert_array_equal(S[0], U[0, [2, 3, 4, 4, 4]])
    np.testing.assert_array_equal(S[1], U[1])
    np.testing.assert_array_equal(shift_controls(U, 9)[:, :], np.repeat(U[:, -1:], 5, 1))


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_backends_agree_with_warm_start_and_rate_limit(backend):
    """The compiled kernel and the numpy path give the same controls (to rounding),
    including the warm-start choice, early stopping and the steering-rate limit."""
    p = VehicleParams(max_steer_rate_radps=0.5)
    start, ref, prev = _random_cases(40, seed=7, params=p)
    warm = shift_controls(track(start, ref, p, ILQRConfig(backend="numpy")), 3)
    warm[::3] = 0.0  # some useless warm starts: the feedforward start wins there
    kw = dict(prev_control=prev, warm_start=warm)
    np.testing.assert_allclose(track(start, ref, p, ILQRConfig(backend=_backend(backend)), **kw),
                               track(start, ref, p, ILQRConfig(backend="numpy"), **kw), atol=1e-7)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_warm_start_tracks_as_well_as_cold_start(backend):
    """Closed loop: execute 4 steps of a plan, re-plan on the same expert. Warm-started from
    the shifted previous solution the tracker reaches the cold-started cost (or better), and a
    useless warm start (full braking) changes nothing: the feedforward start is kept."""
    s0, X = _expert()
    wp = X[:, 5::5, :2]
    U1 = track(s0, reference_from_waypoints(s0, wp), P, ILQRConfig(backend=_backend(backend)))
    h = 4
    Xs = rollout(s0, U1, P)
    now = Xs[:, h]
    # the expert's remaining path, re-sampled from the new state's time
    X2 = np.concatenate([X[:, h:], np.repeat(X[:, -1:], h, 1)], 1)
    ref2 = reference_from_waypoints(now, X2[:, 5::5, :2])
    prev = U1[:, h - 1]
    cfg = ILQRConfig(backend=_backend(backend))
    cost = lambda U: _cost(rollout(now, U, P), U, ref2, prev, np.ones(3), cfg)  # noqa: E731
    cold = track(now, ref2, P, cfg, prev_control=prev)
    warm = track(now, ref2, P, cfg, prev_control=prev, warm_start=shift_controls(U1, h))
    assert (cost(warm) <= cost(cold) * (1 + 1e-6) + 1e-9).all(), (cost(warm), cost(cold))
    assert (_rms(rollout(now, warm, P)[:, 1:], ref2) < 0.3).all()
    brake = np.tile([-P.max_decel_mps2, 0.0], (3, H, 1))
    np.testing.assert_array_equal(track(now, ref2, P, cfg, prev_control=prev, warm_start=brake), cold)
    with pytest.raises(ValueError, match="warm_start"):
        track(now, ref2, P, cfg, warm_start=brake[:, :5])
