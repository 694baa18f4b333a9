"""Batched iLQR trajectory tracker for the kinematic bicycle (numpy, vectorised over B).

Minimises, for each of B environments independently (paper Eq. ilqr),

    J = Σ_{k=1..H} ½‖x_k − x_k^ref‖²_Q  +  Σ_{k=0..H-1} ½‖u_k‖²_R + ½‖u_k − u_{k−1}‖²_Rd

with x = (x, y, yaw, v) (yaw error wrapped to [−π, π)) and u = (accel, steer). The
position error is taken in the reference's heading frame: lateral error quadratic,
longitudinal error pseudo-Huber (quadratic near 0, linear beyond ``lon_huber_m``), so an
infeasible reference (a stop closer than the braking distance) is met by braking
straight rather than by swerving or turning around to shorten the path. The rate
term makes the previous control part of the state, so the recursion runs on a 6-D
augmented state z = (x, y, yaw, v, a_prev, δ_prev); ``u_{−1}`` is ``prev_control`` when
given, otherwise the rate term is dropped at k = 0.

Control limits are handled by clamping in the forward pass (the rolled-out nominal is
always the clamped sequence, so ``dynamics.rollout(state0, track(...))`` reproduces the
tracker's own prediction). A backtracking line search over a fixed set of step sizes is
evaluated for all environments at once; each environment keeps its best step if it
lowers its cost, otherwise it keeps its controls and raises its own Levenberg–Marquardt
regularisation μ on Q_uu. At a standstill the forward pass holds braking at 0 (it has
no effect there) so the optimiser's one-sided derivative cannot accumulate effort.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rad2cli.geometry import wrap_angle
from rad2cli.sim.dynamics import VehicleParams, _advance, jacobians


@dataclass(frozen=True)
class ILQRConfig:
    """Tracker horizon, cost weights and solver settings (costs are dimensionless)."""

    horizon_steps: int = 40
    """Horizon H in steps (40 × 0.1 s = 4 s) for building references
    (``reference_from_waypoints(..., horizon_steps=cfg.horizon_steps)``); ``track``
    optimises as many controls as the reference has steps."""
    iterations: int = 5
    """iLQR iterations (backward pass + line search each)."""
    w_lon: float = 1.0
    """Weight on squared longitudinal position error (along the reference heading), per m²,
    near zero; pseudo-Huber beyond ``lon_huber_m``."""
    lon_huber_m: float = 1.0
    """Scale (m) past which the longitudinal error cost grows linearly instead of quadratically."""
    w_lat: float = 2.0
    """Weight on squared lateral position error, per m²."""
    w_yaw: float = 10.0
    """Weight on squared (wrapped) heading error, per rad²."""
    w_speed: float = 0.2
    """Weight on squared speed error, per (m/s)²."""
    w_accel: float = 0.02
    """Control effort on acceleration, per (m/s²)²."""
    w_steer: float = 0.2
    """Control effort on steering angle, per rad²."""
    w_accel_rate: float = 0.05
    """Penalty on the change of acceleration between steps, per (m/s²)²."""
    w_steer_rate: float = 5.0
    """Penalty on the change of steering between steps, per rad²."""
    terminal_scale: float = 2.0
    """Multiplier on the state weights of the last reference state."""
    line_search: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1, 0.03)
    """Step sizes tried on the feedforward term, all at once."""
    mu_init: float = 1e-6
    """Initial Levenberg–Marquardt regularisation added to Q_uu."""
    mu_max: float = 1e4
    """Largest regularisation (an environment that keeps failing stops moving)."""


def reference_from_waypoints(
    state0: np.ndarray,
    waypoints: np.ndarray,
    waypoint_dt_s: float = 0.5,
    dt_s: float = 0.1,
    horizon_steps: int = 40,
    stationary_speed_mps: float = 0.3,
) -> np.ndarray:
    """Densify planned waypoints into a tracker reference.

    state0:    (B, 4) current x, y, yaw, v (world).
    waypoints: (B, Tp, 2) world x, y at ``waypoint_dt_s · (1..Tp)`` s after now.
    Returns ref (B, H, 4) = x, y, yaw, v at ``dt_s · (1..H)`` s, H = ``horizon_steps``.

    The path through the current position and the waypoints is a cubic Hermite spline in
    time, per coordinate, with shape-preserving (PCHIP / Fritsch–Butland) tangents at the
    waypoints so that a plan that stops does not overshoot and come back. The tangent at
    now is the ego's current velocity vector (the reference starts consistent with the
    state), shortened per coordinate to at most 3× the first segment's slope
    (Fritsch–Carlson bound) so it cannot overshoot either. Yaw is the direction of the
    spline's velocity and speed its magnitude (exact time derivative of the interpolant
    rather than a difference quotient). The previous yaw (ultimately the current yaw) is
    kept where the speed is below ``stationary_speed_mps`` (a near-zero velocity has no
    meaningful direction) or where the direction turns by more than 90° from it (the
    vehicle never reverses, so such a reference is a stop, and its speed is set to 0).
    Times after the last waypoint hold the last waypoint at zero speed.
    """
    state0 = np.asarray(state0, dtype=np.float64)
    wp = np.asarray(waypoints, dtype=np.float64)
    B, Tp = wp.shape[0], wp.shape[1]
    w = float(waypoint_dt_s)
    P = np.concatenate([state0[:, None, :2], wp], 1)  # (B, Tp+1, 2) knots at j·w
    slope = np.diff(P, axis=1) / w  # (B, Tp, 2) secant velocities
    m = np.empty_like(P)
    v0 = state0[:, 3:4] * np.stack([np.cos(state0[:, 2]), np.sin(state0[:, 2])], -1)
    same = np.sign(v0) == np.sign(slope[:, 0])
    m[:, 0] = np.where(same, np.sign(v0) * np.minimum(np.abs(v0), 3.0 * np.abs(slope[:, 0])), v0)
    if Tp >= 2:
        d0, d1 = slope[:, :-1], slope[:, 1:]
        prod = d0 * d1
        m[:, 1:-1] = np.where(prod > 0, 2.0 * prod / np.where(prod > 0, d0 + d1, 1.0), 0.0)
    m[:, -1] = slope[:, -1]

    t = dt_s * np.arange(1, horizon_steps + 1)
    beyond = t > Tp * w + 1e-9
    tc = np.minimum(t, Tp * w)
    j = np.minimum(np.floor(tc / w + 1e-9).astype(np.int64), Tp - 1)
    u = (tc - j * w) / w
    u2, u3 = u * u, u * u * u
    h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2
    d00, d10, d01, d11 = 6 * u2 - 6 * u, 3 * u2 - 4 * u + 1, -6 * u2 + 6 * u, 3 * u2 - 2 * u
    P0, P1, m0, m1 = P[:, j], P[:, j + 1], m[:, j], m[:, j + 1]  # (B, H, 2)
    c = lambda a: a[None, :, None]  # noqa: E731  (H,) -> (1, H, 1)
    pos = c(h00) * P0 + c(h10) * w * m0 + c(h01) * P1 + c(h11) * w * m1
    vel = (c(d00) * P0 + c(d10) * w * m0 + c(d01) * P1 + c(d11) * w * m1) / w
    vel[:, beyond] = 0.0
    speed = np.linalg.norm(vel, axis=-1)

    heading = np.arctan2(vel[..., 1], vel[..., 0])
    yaw = np.empty((B, horizon_steps))
    prev = state0[:, 2].copy()
    for k in range(horizon_steps):  # sequential hold; H small, vectorised over B
        turn = wrap_angle(heading[:, k] - prev)
        hold = (speed[:, k] < stationary_speed_mps) | (np.abs(turn) > 0.5 * np.pi)
        speed[:, k] = np.where(np.abs(turn) > 0.5 * np.pi, 0.0, speed[:, k])
        prev = np.where(hold, prev, prev + turn)  # continuous (unwrapped) yaw
        yaw[:, k] = prev
    return np.concatenate([pos, yaw[..., None], speed[..., None]], -1)


def _initial_controls(state0: np.ndarray, ref: np.ndarray, params: VehicleParams) -> np.ndarray:
    """Feedforward guess from the reference: accel from speed differences, steer from
    the curvature yaw change / distance."""
    dt, L = params.dt_s, params.wheelbase_m
    v = np.concatenate([state0[:, None, 3], ref[..., 3]], 1)
    yaw = np.concatenate([state0[:, None, 2], ref[..., 2]], 1)
    accel = np.diff(v, axis=1) / dt
    ds = np.maximum(0.5 * (v[:, 1:] + v[:, :-1]) * dt, 1e-3)
    kappa = wrap_angle(np.diff(yaw, axis=1)) / ds
    steer = np.arctan(L * kappa) * (v[:, 1:] + v[:, :-1] > 0.2)
    return np.stack([accel, steer], -1)


def _state_terms(X1: np.ndarray, ref: np.ndarray, cfg: ILQRConfig, grad: bool = True):
    """State cost of states X1 (..., H, 4) against ref (..., H, 4).

    Position error is split in the reference's heading frame: lateral error is
    quadratic; longitudinal error is pseudo-Huber with scale ``lon_huber_m`` so that a
    reference the vehicle cannot keep up with (an impossible stop, a jump ahead) pulls
    with bounded force and is not chased by swerving or turning around.
    Returns cost (..., H) and, with ``grad``, gradient (..., H, 4), Gauss–Newton
    Hessian (..., H, 4, 4).
    """
    scale = np.ones(X1.shape[-2])
    scale[-1] = cfg.terminal_scale
    c, s = np.cos(ref[..., 2]), np.sin(ref[..., 2])
    ex, ey = X1[..., 0] - ref[..., 0], X1[..., 1] - ref[..., 1]
    elon, elat = c * ex + s * ey, -s * ex + c * ey
    eyaw = wrap_angle(X1[..., 2] - ref[..., 2])
    ev = X1[..., 3] - ref[..., 3]
    d = cfg.lon_huber_m
    q = np.sqrt(1.0 + (elon / d) ** 2)
    cost = scale * (cfg.w_lon * d * d * (q - 1.0) + 0.5 * (cfg.w_lat * elat**2 + cfg.w_yaw * eyaw**2 + cfg.w_speed * ev**2))
    if not grad:
        return cost
    glon = scale * cfg.w_lon * elon / q
    hlon = scale * cfg.w_lon / q**3
    hlat = scale * cfg.w_lat
    glat = hlat * elat
    g = np.stack([c * glon - s * glat, s * glon + c * glat, scale * cfg.w_yaw * eyaw, scale * cfg.w_speed * ev], -1)
    Hm = np.zeros(X1.shape[:-1] + (4, 4))
    Hm[..., 0, 0] = c * c * hlon + s * s * hlat
    Hm[..., 1, 1] = s * s * hlon + c * c * hlat
    Hm[..., 0, 1] = Hm[..., 1, 0] = c * s * (hlon - hlat)
    Hm[..., 2, 2] = scale * cfg.w_yaw
    Hm[..., 3, 3] = scale * cfg.w_speed
    return cost, g, Hm


def _cost(X, U, ref, prev_u, has_prev, cfg: ILQRConfig):
    """Total cost (...,) of states (..., H+1, 4) and controls (..., H, 2)."""
    r = np.array([cfg.w_accel, cfg.w_steer])
    rd = np.array([cfg.w_accel_rate, cfg.w_steer_rate])
    c = _state_terms(X[..., 1:, :], ref, cfg, grad=False).sum(-1)
    c = c + 0.5 * (r * U * U).sum((-1, -2))
    du = np.diff(U, axis=-2)
    c = c + 0.5 * (rd * du * du).sum((-1, -2))
    d0 = U[..., 0, :] - prev_u
    return c + 0.5 * has_prev * (rd * d0 * d0).sum(-1)


def _forward(z0, U_nom, Z_nom, kff, K, alpha, params, steer_rate, prev_steer):
    """Closed-loop forward pass u_k = u_nom + α·k + K (z_k − z_nom) for all step sizes
    ``alpha`` (nA,) at once: returns X (nA, B, H+1, 4), U (nA, B, H, 2). Controls are
    clamped here (limits, steering rate)."""
    nA = len(alpha)
    B, H = U_nom.shape[:2]
    X = np.empty((nA, B, H + 1, 4))
    U = np.empty((nA, B, H, 2))
    X[:, :, 0] = z0[:, :4]
    z = np.empty((nA, B, 6, 1))  # current augmented state (x, u_prev)
    z[..., 4:, 0] = z0[:, 4:]
    # Everything but the feedback on the current state, for all steps at once.
    u_open = U_nom + alpha[:, None, None, None] * kff - np.matmul(K, Z_nom[:, :H, :, None])[..., 0]
    prev = None if prev_steer is None else np.broadcast_to(prev_steer, (nA, B))
    amax, amin, smax = params.max_accel_mps2, -params.max_decel_mps2, params.max_steer_rad
    for k in range(H):
        z[..., :4, 0] = X[:, :, k]
        u = u_open[:, :, k] + np.matmul(K[:, k], z)[..., 0]
        # Limits. At a standstill braking does nothing; hold it at 0 so that the
        # optimiser's one-sided derivative there (dynamics.jacobians) cannot pile up effort.
        a = np.maximum(np.minimum(u[..., 0], amax), np.where(X[:, :, k, 3] > 0.0, amin, 0.0))
        d = np.maximum(np.minimum(u[..., 1], smax), -smax)
        if steer_rate is not None:
            if prev is not None:  # no previous steer known at k = 0 without prev_control
                d = np.minimum(np.maximum(d, prev - steer_rate), prev + steer_rate)
            prev = d
        U[:, :, k, 0] = a
        U[:, :, k, 1] = d
        z[..., 4, 0] = a
        z[..., 5, 0] = d
        _advance(X[:, :, k], a, d, params, out=X[:, :, k + 1])
    return X, U


def track(
    state0: np.ndarray,
    ref: np.ndarray,
    params: VehicleParams = VehicleParams(),
    cfg: ILQRConfig = ILQRConfig(),
    prev_control: np.ndarray | None = None,
    init_controls: np.ndarray | None = None,
) -> np.ndarray:
    """Controls (B, H, 2) that track ``ref`` from ``state0``.

    state0:        (B, 4) x, y, yaw, v.
    ref:           (B, H, 4) x, y, yaw, v targets for the states after each control,
                   i.e. at ``params.dt_s · (1..H)`` s (see ``reference_from_waypoints``);
                   H may differ from ``cfg.horizon_steps`` (the reference decides).
    prev_control:  (B, 2) control applied last step (steering-rate limit and rate cost
                   at k = 0); None: no coupling to the past.
    init_controls: (B, H, 2) warm start; None: a feedforward guess from the reference.
    Returns controls within the vehicle limits (steering rate included when set).
    """
    state0 = np.asarray(state0, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    B, H = ref.shape[:2]
    has_prev = np.zeros(B) if prev_control is None else np.ones(B)
    prev_u = np.zeros((B, 2)) if prev_control is None else np.asarray(prev_control, dtype=np.float64)
    steer_rate = None if params.max_steer_rate_radps is None else params.max_steer_rate_radps * params.dt_s
    prev_steer = prev_u[:, 1] if prev_control is not None else None

    r = np.array([cfg.w_accel, cfg.w_steer])
    rd = np.array([cfg.w_accel_rate, cfg.w_steer_rate])

    U0 = _initial_controls(state0, ref, params) if init_controls is None else np.asarray(init_controls, dtype=np.float64)
    z0 = np.concatenate([state0, prev_u], -1)
    zero_k = np.zeros((B, H, 2))
    zero_K = np.zeros((B, H, 2, 6))
    Z_dummy = np.zeros((B, H + 1, 6))
    # Initial nominal: the clamped warm start rolled out open loop.
    X, U = _forward(z0, U0, Z_dummy, zero_k, zero_K, np.array([0.0]), params, steer_rate, prev_steer)
    X, U = X[0], U[0]
    J = _cost(X, U, ref, prev_u, has_prev, cfg)
    mu = np.full(B, cfg.mu_init)
    alphas = np.asarray(cfg.line_search, dtype=np.float64)

    for _ in range(cfg.iterations):
        # Linearise along the nominal (all H at once): F = [A | B] of the augmented system
        # z' = (f(x, u), u), and the stage cost's gradient l and Hessian L in (z, u).
        A4, B4 = jacobians(X[:, :-1], U, params)
        F = np.zeros((B, H, 6, 8))
        F[..., :4, :4] = A4
        F[..., :4, 6:] = B4
        F[..., 4, 6] = 1.0
        F[..., 5, 7] = 1.0
        Ft = np.ascontiguousarray(F.swapaxes(-1, -2))
        rd_k = np.broadcast_to(rd, (B, H, 2)).copy()
        rd_k[:, 0] *= has_prev[:, None]
        du = U - np.concatenate([prev_u[:, None], U[:, :-1]], 1)
        # State cost of x_k (k ≥ 1) sits in stage k; x_H's in the terminal value.
        _, gx, hx = _state_terms(X[:, 1:], ref, cfg)  # wrt x_{k+1}: (B, H, 4), (B, H, 4, 4)
        l = np.zeros((B, H, 8))
        l[:, 1:, :4] = gx[:, :-1]
        l[..., 4:6] = -rd_k * du
        l[..., 6:] = r * U + rd_k * du
        L = np.zeros((B, H, 8, 8))
        L[:, 1:, :4, :4] = hx[:, :-1]
        for i in range(2):  # rate cost ½(u − u_prev)ᵀRd(u − u_prev), effort, regularisation
            L[..., 4 + i, 4 + i] = rd_k[..., i]
            L[..., 4 + i, 6 + i] = L[..., 6 + i, 4 + i] = -rd_k[..., i]
            L[..., 6 + i, 6 + i] = r[i] + rd_k[..., i] + mu[:, None]
        Z = np.concatenate([X, np.concatenate([prev_u[:, None], U], 1)], -1)  # (B, H+1, 6)

        Vx = np.zeros((B, 6, 1))
        Vxx = np.zeros((B, 6, 6))
        Vx[:, :4, 0] = gx[:, -1]
        Vxx[:, :4, :4] = hx[:, -1]
        G = np.empty((B, H, 2, 7))  # [k | K] before the sign flip
        for k in range(H - 1, -1, -1):
            Qf = np.matmul(Ft[:, k], np.matmul(Vxx, F[:, k])) + L[:, k]  # (B, 8, 8)
            q = np.matmul(Ft[:, k], Vx)[..., 0] + l[:, k]  # (B, 8)
            # Solve Quu [k | K] = [Qu | Qux] in closed form (2 × 2 stack).
            M = np.concatenate([q[:, 6:, None], Qf[:, 6:, :6]], -1)  # (B, 2, 7)
            a, b, c, d = Qf[:, 6, 6, None], Qf[:, 6, 7, None], Qf[:, 7, 6, None], Qf[:, 7, 7, None]
            inv_det = 1.0 / (a * d - b * c)
            g = np.stack([(d * M[:, 0] - b * M[:, 1]) * inv_det, (a * M[:, 1] - c * M[:, 0]) * inv_det], 1)
            G[:, k] = g
            # V = Q_zz − Q_zu Quu⁻¹ Q_uz (and likewise for the gradient).
            S = np.matmul(Qf[:, :6, 6:], g)  # (B, 6, 7)
            Vx = q[:, :6, None] - S[:, :, :1]
            Vxx = Qf[:, :6, :6] - S[:, :, 1:]
            Vxx = 0.5 * (Vxx + Vxx.swapaxes(-1, -2))
        kff, K = -G[..., 0], -G[..., 1:]

        Xa, Ua = _forward(z0, U, Z, kff, K, alphas, params, steer_rate, prev_steer)
        Ja = _cost(Xa, Ua, ref, prev_u[None], has_prev[None], cfg)  # (nA, B)
        best = np.argmin(Ja, 0)
        Jb = Ja[best, np.arange(B)]
        better = Jb < J
        X = np.where(better[:, None, None], Xa[best, np.arange(B)], X)
        U = np.where(better[:, None, None], Ua[best, np.arange(B)], U)
        J = np.where(better, Jb, J)
        mu = np.where(better, np.maximum(mu * 0.1, cfg.mu_init), np.minimum(mu * 10.0, cfg.mu_max))
    return U
