"""Compiled path of :func:`rad2cli.sim.ilqr.track` (numba; used when numba is installed).

The same algorithm as the numpy path, written per environment in scalar loops: the
numpy path's time goes to numpy's per-call overhead in the sequential H-step loops
(forward passes and backward recursion on arrays of a few hundred numbers), which a
compiled loop does not have. Per environment and iteration:

- linearise the bicycle along the nominal (``dynamics.jacobians``, same formulas) and the
  state cost (``ilqr._state_terms``: Gauss–Newton Hessian of the lateral / pseudo-Huber
  longitudinal / heading / speed terms);
- backward recursion on the augmented state z = (x, u_prev) with the block structure
  written out (x' = A x + B u, u_prev' = u, so the u_prev rows of the transition are the
  identity on u and the rate cost ½(u − u_prev)ᵀRd(u − u_prev) is the only coupling):

      T    = Vxx B + Vxp
      Qxx  = Aᵀ Vxx A + Lxx        Qxu = Aᵀ T
      Quu  = Bᵀ T + Vxpᵀ B + Vpp + R + Rd + μ I
      qx   = Aᵀ vx + lx            qu  = Bᵀ vx + vp + lu
      k    = −Quu⁻¹ qu,  Kx = −Quu⁻¹ Qux,  Kp = Quu⁻¹ Rd
      Vxx' = Qxx + Qxu Kx,  Vxp' = Qxu Kp,  Vpp' = Rd − Rd Kp
      vx'  = qx + Qxu k,    vp'  = lp − Rd k

- the closed-loop forward pass for every step size of the line search (clamped exactly as
  the numpy path: limits, standstill, steering rate), its cost, the same acceptance,
  Levenberg–Marquardt and convergence rules. An environment that has converged stops
  (no batch-wide loop here).

Results equal the numpy path to rounding (tests/sim/test_ilqr.py compares them).
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _advance(x, y, yaw, v, a, d, dt, inv_l, vmax):
    """``dynamics.advance`` for one state (same operation order)."""
    v_raw = a * dt + v
    v_next = min(max(v_raw, 0.0), vmax)
    ds = (v + v_next) * (0.5 * dt)
    if v_raw < 0.0:
        ds = v * v / max(-2.0 * a, 1e-12)
    dth = math.tan(d) * (ds * inv_l)
    h = 0.5 * dth
    hs = h if h != 0.0 else 1e-300
    chord = math.sin(hs) * ds / hs
    mid = yaw + h
    return x + chord * math.cos(mid), y + chord * math.sin(mid), yaw + dth, v_next


@_jit
def _wrap_mod(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@_jit
def _wrap_floor(a):
    return a - (2.0 * math.pi) * math.floor((a + math.pi) * (0.5 / math.pi))


@_jit
def _forward(z0, U, kff, K, Zn, alpha, closed, Z, veh, rate, rate0):
    """One forward pass into Z (H+1, 6): u_k = U_k + α kff_k + K_k (z_k − Zn_k) (closed) or U_k."""
    dt, inv_l, vmax, amax, amin, smax = veh[0], veh[1], veh[2], veh[3], veh[4], veh[5]
    H = U.shape[0]
    for j in range(6):
        Z[0, j] = z0[j]
    for k in range(H):
        u0 = U[k, 0]
        u1 = U[k, 1]
        if closed:
            f0 = 0.0
            f1 = 0.0
            for j in range(6):
                dz = Z[k, j] - Zn[k, j]
                f0 += K[k, 0, j] * dz
                f1 += K[k, 1, j] * dz
            u0 = u0 + alpha * kff[k, 0] + f0
            u1 = u1 + alpha * kff[k, 1] + f1
        a = min(u0, amax)
        a = max(a, amin if Z[k, 3] > 0.0 else 0.0)
        d = max(min(u1, smax), -smax)
        if rate >= 0.0 and (k > 0 or rate0):
            prev = Z[k, 5]
            d = min(max(d, prev - rate), prev + rate)
        x, y, yaw, v = _advance(Z[k, 0], Z[k, 1], Z[k, 2], Z[k, 3], a, d, dt, inv_l, vmax)
        Z[k + 1, 0] = x
        Z[k + 1, 1] = y
        Z[k + 1, 2] = yaw
        Z[k + 1, 3] = v
        Z[k + 1, 4] = a
        Z[k + 1, 5] = d


@_jit
def _cost(Z, ref, rc, rs, w, prev_u, has_prev):
    """``ilqr._cost`` of one candidate Z (H+1, 6)."""
    w_lon, dh, w_lat, w_yaw, w_speed, w_acc, w_steer, w_acc_rate, w_steer_rate, term = (
        w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7], w[8], w[9])
    H = ref.shape[0]
    J = 0.0
    for k in range(H):
        ex = Z[k + 1, 0] - ref[k, 0]
        ey = Z[k + 1, 1] - ref[k, 1]
        elon = rc[k] * ex + rs[k] * ey
        elat = rc[k] * ey - rs[k] * ex
        eyaw = _wrap_floor(Z[k + 1, 2] - ref[k, 2])
        ev = Z[k + 1, 3] - ref[k, 3]
        q = elon * (1.0 / dh)
        q = math.sqrt(q * q + 1.0) - 1.0
        c = (w_lon * dh * dh) * q + (0.5 * w_lat) * (elat * elat) + (0.5 * w_yaw) * (eyaw * eyaw) \
            + (0.5 * w_speed) * (ev * ev)
        J += c * (term if k == H - 1 else 1.0)
    for k in range(H):
        a, d = Z[k + 1, 4], Z[k + 1, 5]
        J += (0.5 * w_acc) * (a * a) + (0.5 * w_steer) * (d * d)
        if k > 0:
            da, dd = a - Z[k, 4], d - Z[k, 5]
            J += (0.5 * w_acc_rate) * (da * da) + (0.5 * w_steer_rate) * (dd * dd)
    da, dd = Z[1, 4] - prev_u[0], Z[1, 5] - prev_u[1]
    J += has_prev * ((0.5 * w_acc_rate) * (da * da) + (0.5 * w_steer_rate) * (dd * dd))
    return J


@_jit
def _jacobians(x, u, veh, A, Bm):
    """``dynamics.jacobians`` at one (state, control) into A (4, 4), Bm (4, 2)."""
    dt, _, vmax = veh[0], veh[1], veh[2]
    L = veh[6]
    yaw, v = x[2], x[3]
    a, d = u[0], u[1]
    v_raw = a * dt + v
    capped = v_raw > vmax
    v_next = min(max(v_raw, 0.0), vmax)
    ds = (v + v_next) * (0.5 * dt)
    if v_raw < 0.0:
        ds = v * v / max(-2.0 * a, 1e-12)
    stopped = v_raw < 0.0 and v > 1e-6
    neg_a = max(-a, 1e-12)
    if stopped:
        dds_dv = v / neg_a
        dds_da = v * v / (2.0 * neg_a * neg_a)
    elif capped:
        dds_dv = 0.5 * dt
        dds_da = 0.0
    else:
        dds_dv = dt
        dds_da = 0.5 * dt * dt
    free = not (stopped or capped)
    dvn_dv = 1.0 if free else 0.0
    dvn_da = dt if free else 0.0
    tan_d = math.tan(d)
    kappa = tan_d / L
    dkappa = (1.0 + tan_d * tan_d) / L
    dth = kappa * ds
    h = 0.5 * dth
    if abs(h) < 1e-4:
        f = 1.0 - h * h / 6.0
        df = -h / 6.0
    else:
        f = math.sin(h) / h
        df = 0.5 * (h * math.cos(h) - math.sin(h)) / (h * h)
    mid = yaw + h
    c, s = math.cos(mid), math.sin(mid)
    chord = ds * f
    dchord_dds = f + ds * df * kappa
    dmid_dds = 0.5 * kappa
    dchord_dd = ds * df * ds * dkappa
    dmid_dd = 0.5 * ds * dkappa
    for i in range(4):
        for j in range(4):
            A[i, j] = 0.0
        Bm[i, 0] = 0.0
        Bm[i, 1] = 0.0
    A[0, 0] = 1.0
    A[1, 1] = 1.0
    A[2, 2] = 1.0
    A[0, 2] = -chord * s
    A[1, 2] = chord * c
    gx = dchord_dds * c - chord * s * dmid_dds
    gy = dchord_dds * s + chord * c * dmid_dds
    A[0, 3] = gx * dds_dv
    A[1, 3] = gy * dds_dv
    A[2, 3] = kappa * dds_dv
    A[3, 3] = dvn_dv
    Bm[0, 0] = gx * dds_da
    Bm[1, 0] = gy * dds_da
    Bm[2, 0] = kappa * dds_da
    Bm[3, 0] = dvn_da
    Bm[0, 1] = dchord_dd * c - chord * s * dmid_dd
    Bm[1, 1] = dchord_dd * s + chord * c * dmid_dd
    Bm[2, 1] = ds * dkappa


@_jit
def _state_grad(x1, r, rc, rs, w, scale, g, Hm):
    """``ilqr._state_terms`` gradient g (4,) and Gauss–Newton Hessian Hm (4, 4) of one state."""
    w_lon, dh, w_lat, w_yaw, w_speed = w[0], w[1], w[2], w[3], w[4]
    ex, ey = x1[0] - r[0], x1[1] - r[1]
    elon = rc * ex + rs * ey
    elat = -rs * ex + rc * ey
    eyaw = _wrap_mod(x1[2] - r[2])
    ev = x1[3] - r[3]
    q = math.sqrt(1.0 + (elon / dh) ** 2)
    glon = scale * w_lon * elon / q
    hlon = scale * w_lon / q**3
    hlat = scale * w_lat
    glat = hlat * elat
    g[0] = rc * glon - rs * glat
    g[1] = rs * glon + rc * glat
    g[2] = scale * w_yaw * eyaw
    g[3] = scale * w_speed * ev
    for i in range(4):
        for j in range(4):
            Hm[i, j] = 0.0
    Hm[0, 0] = rc * rc * hlon + rs * rs * hlat
    Hm[1, 1] = rs * rs * hlon + rc * rc * hlat
    Hm[0, 1] = Hm[1, 0] = rc * rs * (hlon - hlat)
    Hm[2, 2] = scale * w_yaw
    Hm[3, 3] = scale * w_speed


@_jit
def _track_one(z0, ref, U0, W, use_w, has_prev, rate0, veh, rate, w, alphas, iterations, rtol, mu_init, mu_max,
               out, ws):
    H = ref.shape[0]
    nA = alphas.shape[0]
    Z, Zc, Zbest, K, kff, A, Bm, gx, hx = ws
    rc = np.empty(H)
    rs = np.empty(H)
    for k in range(H):
        rc[k] = math.cos(ref[k, 2])
        rs[k] = math.sin(ref[k, 2])
    prev_u = z0[4:6]
    w_acc, w_steer, w_acc_rate, w_steer_rate, term = w[5], w[6], w[7], w[8], w[9]
    _forward(z0, U0, kff, K, Z, 0.0, False, Z, veh, rate, rate0)
    J = _cost(Z, ref, rc, rs, w, prev_u, has_prev)
    if use_w:
        _forward(z0, W, kff, K, Zc, 0.0, False, Zc, veh, rate, rate0)
        Jw = _cost(Zc, ref, rc, rs, w, prev_u, has_prev)
        if Jw < J:
            J = Jw
            Z[:, :] = Zc
    mu = mu_init
    Uk = np.empty((H, 2))
    for _ in range(iterations):
        # linearise along the nominal
        for k in range(H):
            _jacobians(Z[k, :4], Z[k + 1, 4:], veh, A[k], Bm[k])
            _state_grad(Z[k + 1, :4], ref[k], rc[k], rs[k], w, term if k == H - 1 else 1.0, gx[k], hx[k])
        # backward recursion (module docstring)
        Vxx = hx[H - 1].copy()
        vx = gx[H - 1].copy()
        Vxp = np.zeros((4, 2))
        Vpp = np.zeros((2, 2))
        vp = np.zeros(2)
        T = np.empty((4, 2))
        Qxx = np.empty((4, 4))
        Qxu = np.empty((4, 2))
        qx = np.empty(4)
        for k in range(H - 1, -1, -1):
            Ak, Bk = A[k], Bm[k]
            rdk0 = w_acc_rate * (has_prev if k == 0 else 1.0)
            rdk1 = w_steer_rate * (has_prev if k == 0 else 1.0)
            u0, u1 = Z[k + 1, 4], Z[k + 1, 5]
            du0, du1 = u0 - Z[k, 4], u1 - Z[k, 5]
            for i in range(4):
                for j in range(2):
                    acc = Vxp[i, j]
                    for m in range(4):
                        acc += Vxx[i, m] * Bk[m, j]
                    T[i, j] = acc
            # Qxx = Aᵀ Vxx A + Lxx, Qxu = Aᵀ T, qx = Aᵀ vx + lx
            for i in range(4):
                for j in range(4):
                    acc = 0.0
                    for m in range(4):
                        am = Ak[m, i]
                        if am != 0.0:
                            t = 0.0
                            for n in range(4):
                                t += Vxx[m, n] * Ak[n, j]
                            acc += am * t
                    Qxx[i, j] = acc + (hx[k - 1, i, j] if k > 0 else 0.0)
                for j in range(2):
                    acc = 0.0
                    for m in range(4):
                        acc += Ak[m, i] * T[m, j]
                    Qxu[i, j] = acc
                acc = 0.0
                for m in range(4):
                    acc += Ak[m, i] * vx[m]
                qx[i] = acc + (gx[k - 1, i] if k > 0 else 0.0)
            # Quu, qu
            q00 = Vpp[0, 0] + w_acc + rdk0 + mu
            q01 = Vpp[0, 1]
            q10 = Vpp[1, 0]
            q11 = Vpp[1, 1] + w_steer + rdk1 + mu
            qu0 = vp[0] + w_acc * u0 + rdk0 * du0
            qu1 = vp[1] + w_steer * u1 + rdk1 * du1
            for m in range(4):
                q00 += Bk[m, 0] * T[m, 0] + Vxp[m, 0] * Bk[m, 0]
                q01 += Bk[m, 0] * T[m, 1] + Vxp[m, 0] * Bk[m, 1]
                q10 += Bk[m, 1] * T[m, 0] + Vxp[m, 1] * Bk[m, 0]
                q11 += Bk[m, 1] * T[m, 1] + Vxp[m, 1] * Bk[m, 1]
                qu0 += Bk[m, 0] * vx[m]
                qu1 += Bk[m, 1] * vx[m]
            det = q00 * q11 - q01 * q10
            i00, i01, i10, i11 = q11 / det, -q01 / det, -q10 / det, q00 / det
            k0 = -(i00 * qu0 + i01 * qu1)
            k1 = -(i10 * qu0 + i11 * qu1)
            kff[k, 0] = k0
            kff[k, 1] = k1
            for j in range(4):  # Kx = −Quu⁻¹ Qux
                K[k, 0, j] = -(i00 * Qxu[j, 0] + i01 * Qxu[j, 1])
                K[k, 1, j] = -(i10 * Qxu[j, 0] + i11 * Qxu[j, 1])
            # Kp = Quu⁻¹ Rd
            K[k, 0, 4] = i00 * rdk0
            K[k, 0, 5] = i01 * rdk1
            K[k, 1, 4] = i10 * rdk0
            K[k, 1, 5] = i11 * rdk1
            # value update
            for i in range(4):
                for j in range(4):
                    Vxx[i, j] = Qxx[i, j] + Qxu[i, 0] * K[k, 0, j] + Qxu[i, 1] * K[k, 1, j]
                for j in range(2):
                    Vxp[i, j] = Qxu[i, 0] * K[k, 0, 4 + j] + Qxu[i, 1] * K[k, 1, 4 + j]
                vx[i] = qx[i] + Qxu[i, 0] * k0 + Qxu[i, 1] * k1
            for i in range(4):
                for j in range(i + 1, 4):
                    s = 0.5 * (Vxx[i, j] + Vxx[j, i])
                    Vxx[i, j] = s
                    Vxx[j, i] = s
            p00 = rdk0 - rdk0 * K[k, 0, 4]
            p01 = -rdk0 * K[k, 0, 5]
            p10 = -rdk1 * K[k, 1, 4]
            p11 = rdk1 - rdk1 * K[k, 1, 5]
            Vpp[0, 0] = p00
            Vpp[1, 1] = p11
            Vpp[0, 1] = Vpp[1, 0] = 0.5 * (p01 + p10)
            vp[0] = -rdk0 * du0 - rdk0 * k0
            vp[1] = -rdk1 * du1 - rdk1 * k1
        # line search: every step size, keep the best
        for k in range(H):
            Uk[k, 0] = Z[k + 1, 4]
            Uk[k, 1] = Z[k + 1, 5]
        Jb = np.inf
        for ia in range(nA):
            _forward(z0, Uk, kff, K, Z, alphas[ia], True, Zc, veh, rate, rate0)
            Ja = _cost(Zc, ref, rc, rs, w, prev_u, has_prev)
            if Ja < Jb:
                Jb = Ja
                Zbest[:, :] = Zc
        better = Jb < J
        if better:
            Z[:, :] = Zbest
            mu = max(mu * 0.1, mu_init)
        else:
            mu = min(mu * 10.0, mu_max)
        done = rtol > 0.0 and not (abs(J - Jb) > rtol * abs(J))
        if better:
            J = Jb
        if done:
            break
    for k in range(H):
        out[k, 0] = Z[k + 1, 4]
        out[k, 1] = Z[k + 1, 5]


@_jit
def track_batch(state0, ref, U0, W, use_w, prev_u, has_prev, rate0, veh, rate, w, alphas, iterations, rtol,
                mu_init, mu_max):
    """All environments; arguments as ``ilqr.track`` flattened to arrays (see ``ilqr._track_compiled``)."""
    B, H = ref.shape[0], ref.shape[1]
    out = np.empty((B, H, 2))
    ws = (np.empty((H + 1, 6)), np.empty((H + 1, 6)), np.empty((H + 1, 6)), np.zeros((H, 2, 6)), np.zeros((H, 2)),
          np.empty((H, 4, 4)), np.empty((H, 4, 2)), np.empty((H, 4)), np.empty((H, 4, 4)))
    z0 = np.empty(6)
    for b in range(B):
        z0[:4] = state0[b]
        z0[4:] = prev_u[b]
        _track_one(z0, ref[b], U0[b], W[b], use_w, has_prev[b], rate0, veh, rate, w, alphas, iterations, rtol,
                   mu_init, mu_max, out[b], ws)
    return out


@_jit
def hold_yaw(heading, speed, yaw0, stationary):
    """The sequential yaw hold of ``ilqr.reference_from_waypoints`` (same operations): yaw
    (B, H) unwrapped from yaw0 (B,), keeping the previous yaw where the speed is under
    ``stationary`` or the heading turns by more than 90°; such a turn also zeroes the
    speed (B, H) in place."""
    B, H = heading.shape
    yaw = np.empty((B, H))
    for b in range(B):
        prev = yaw0[b]
        for k in range(H):
            turn = _wrap_mod(heading[b, k] - prev)
            back = abs(turn) > 0.5 * np.pi
            if back:
                speed[b, k] = 0.0
            if not (speed[b, k] < stationary or back):
                prev = prev + turn
            yaw[b, k] = prev
    return yaw
