"""Vectorised microscopic traffic in Frenet coordinates: IDM car-following, MOBIL lane
changes, scripted speed profiles and triggered cut-ins, all stepped for every vehicle at
once with numpy. Pedestrians, parked cars and signal stop lines are *scripted entities*
whose (s, d) over time is known in advance; vehicles treat them as obstacles.

Entity index space per step: ``[0, Nv)`` vehicles (index 0 is the ego), then ``Ns``
scripted entities. A vehicle's leader is the nearest entity ahead on its road whose
lateral span (now, or extrapolated ``tau`` seconds along its lateral velocity) overlaps
the vehicle's corridor; that anticipation is what lets drivers react to cut-ins and
pedestrians stepping out before they are in the lane.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .roads import DS_M, Road, anticipated_speed

KIND_VEHICLE, KIND_PEDESTRIAN, KIND_CYCLIST, KIND_STATIC, KIND_PHANTOM = range(5)


@dataclass
class Vehicles:
    """Per-vehicle initial state and driver parameters, each (Nv,). Index 0 is the ego."""

    road: np.ndarray  # int, index into the roads tuple
    lane: np.ndarray  # int, lane index on that road
    s: np.ndarray  # m, centre position along the road
    v: np.ndarray  # m/s, speed (>= 0) along the lane direction
    length: np.ndarray  # m
    width: np.ndarray  # m
    kind: np.ndarray  # KIND_VEHICLE or KIND_CYCLIST
    v0: np.ndarray  # m/s, IDM desired speed
    headway: np.ndarray  # s, IDM time headway T
    a_max: np.ndarray  # m/s^2, IDM maximum acceleration
    b_comf: np.ndarray  # m/s^2, IDM comfortable deceleration
    s0: np.ndarray  # m, IDM jam distance
    b_max: np.ndarray  # m/s^2, physical braking limit
    delay_steps: np.ndarray  # int, reaction delay in steps
    politeness: np.ndarray  # MOBIL politeness p (dimensionless)
    lc_threshold: np.ndarray  # m/s^2, MOBIL incentive threshold
    lc_enabled: np.ndarray  # bool, may decide lane changes itself
    lc_duration_s: np.ndarray  # s, duration of a lane change
    hesitation: np.ndarray  # int, MOBIL evaluations (one per second) the incentive must persist
    lat_margin: np.ndarray  # m, extra half-width of the corridor scanned for leaders
    tau_scale: np.ndarray  # scales the anticipation horizon of obstacles' lateral motion
    d_offset: np.ndarray  # m, lateral offset from the lane centre (cyclists keep right)
    lat_accel: np.ndarray  # m/s^2, comfortable lateral acceleration in curves


@dataclass
class Scripted:
    """Entities with a precomputed path: arrays (T, Ns) unless noted."""

    road: np.ndarray  # (Ns,) int
    s: np.ndarray  # m
    d: np.ndarray  # m
    v_long: np.ndarray  # m/s, signed velocity along +s
    d_dot: np.ndarray  # m/s, lateral velocity
    active: np.ndarray  # bool: exists and obstructs at this step
    length: np.ndarray  # (Ns,) m
    width: np.ndarray  # (Ns,) m
    tau: np.ndarray  # (Ns,) s, lateral anticipation horizon others use for it
    kind: np.ndarray  # (Ns,) KIND_*


@dataclass
class CutIn:
    """A forced lane change of ``vehicle`` into ``target_lane`` once it is ahead of the
    ego by at least ``min_gap_m`` (bumper to bumper) and past ``min_s_m``, or from
    ``latest_step`` on into any safe gap; afterwards its speed is pulled to ``post_speed_mps``."""

    vehicle: int
    target_lane: int
    min_gap_m: float
    min_s_m: float
    earliest_step: int
    latest_step: int
    duration_s: float
    post_speed_mps: float
    post_decel_mps2: float
    post_delay_steps: int
    post_steps: int
    fired_step: int = -1


@dataclass
class SpeedScript:
    """Pull vehicle speeds toward a target profile: arrays (T, Nv), NaN where free.
    The scripted acceleration only ever lowers the IDM one, so scripts never cause
    rear-end collisions themselves."""

    v_target: np.ndarray
    decel: np.ndarray  # m/s^2 (positive) largest braking the script asks for
    accel: np.ndarray  # m/s^2 largest acceleration the script allows


@dataclass
class SimResult:
    """Frenet trajectories of the vehicles, arrays (T, Nv)."""

    s: np.ndarray
    d: np.ndarray
    v: np.ndarray
    lane: np.ndarray  # int lane occupied (target lane during a change)
    cut_in_steps: dict = field(default_factory=dict)  # vehicle -> step its cut-in fired


def _idm(v, v0, gap, v_lead, has_lead, T, a, b, s0):
    free = 1.0 - (v / v0) ** 4
    sstar = s0 + np.maximum(0.0, v * T + v * (v - v_lead) / (2.0 * np.sqrt(a * b)))
    inter = np.where(has_lead, (sstar / np.maximum(gap, 0.1)) ** 2, 0.0)
    return a * (free - inter)


def simulate(roads: tuple[Road, ...], veh: Vehicles, scr: Scripted, num_steps: int, dt: float,
             speed: SpeedScript, cut_ins: list[CutIn], mobil_every: int = 10,
             lc_cooldown_s: float = 4.0) -> SimResult:
    """Step all vehicles for ``num_steps`` steps (the state at step 0 is the initial one).

    ``speed`` and ``cut_ins`` are copied, so the same scene can be re-simulated.
    """
    speed = SpeedScript(speed.v_target.copy(), speed.decel.copy(), speed.accel.copy())
    cut_ins = [replace(ci, fired_step=-1) for ci in cut_ins]
    nv, ns = veh.s.size, scr.road.size
    ne = nv + ns
    T = num_steps
    K = max(r.s.size for r in roads)
    L = max(r.num_lanes for r in roads)
    R = len(roads)
    lane_d = np.full((R, L, K), np.nan)
    left_ok = np.zeros((R, L, K), bool)
    right_ok = np.zeros((R, L, K), bool)
    lane_dir = np.zeros((R, L), np.int64)
    for i, r in enumerate(roads):
        k, l = r.s.size, r.num_lanes
        lane_d[i, :l, :k] = r.lane_d
        lane_d[i, :l, k:] = r.lane_d[:, -1:]  # beyond the road end: keep the last offsets
        left_ok[i, :l, :k], right_ok[i, :l, :k] = r.left_ok, r.right_ok
        lane_dir[i, :l] = r.lane_dir
    # Speed caps per (road, direction) at the common agent comfort, and one for the ego.
    caps = np.stack([np.pad(anticipated_speed(r, dr, 2.0, 2.0), (0, K - r.s.size), mode="edge")
                     for r in roads for dr in (1, -1)])
    ego_cap = np.pad(anticipated_speed(roads[int(veh.road[0])], 1, float(veh.lat_accel[0]), 1.5),
                     (0, K - roads[int(veh.road[0])].s.size), mode="edge")
    caps = np.vstack([caps, ego_cap[None]])

    road = veh.road.astype(np.int64)
    lane = veh.lane.astype(np.int64).copy()
    dirv = lane_dir[road, lane].astype(float)
    cap_row = road * 2 + (dirv < 0)
    cap_row[0] = caps.shape[0] - 1
    s = veh.s.astype(float).copy()
    v = veh.v.astype(float).copy()
    idx = np.clip((s / DS_M + 0.5).astype(np.int64), 0, K - 1)
    d = lane_d[road, lane, idx] + veh.d_offset
    d_dot = np.zeros(nv)
    lc_from = lane.copy()
    lc_t0 = np.full(nv, -10**6, dtype=np.int64)
    lc_steps = np.maximum(1, np.rint(veh.lc_duration_s / dt)).astype(np.int64)
    cooldown = int(lc_cooldown_s / dt)
    hes_count = np.zeros(nv, np.int64)
    ar = np.arange(nv)
    a_cap = 1.2 * veh.a_max
    hw_lat = 0.5 * veh.width + veh.lat_margin
    # Lane offsets with gaps filled from the nearest existing point: positions never
    # see NaN (a vehicle past the end of its lane just keeps its offset).
    lane_fill = lane_d.copy()
    for r_ in range(R):
        for l_ in range(L):
            row = lane_fill[r_, l_]
            ok_ = ~np.isnan(row)
            if ok_.any() and not ok_.all():
                row[:] = np.interp(np.arange(K), np.flatnonzero(ok_), row[ok_])

    e_road = np.concatenate([road, scr.road.astype(np.int64)])
    e_len = np.concatenate([veh.length, scr.length])
    e_hw = 0.5 * np.concatenate([veh.width, scr.width])
    e_tau = np.concatenate([np.full(nv, 1.0), scr.tau])
    hw_i = 0.5 * veh.width
    base = (road[:, None] == e_road[None, :])
    base[ar, ar] = False
    base_free = base
    half_len = 0.5 * (veh.length[:, None] + e_len[None, :])
    tau_ego = float(veh.tau_scale[0])
    is_veh_col = np.zeros(ne, bool)
    is_veh_col[:nv] = True
    sqrt_ab = 2.0 * np.sqrt(veh.a_max * veh.b_comf)
    e_s = np.empty(ne)
    e_d = np.empty(ne)
    e_vl = np.empty(ne)
    e_dd = np.empty(ne)
    e_act = np.ones(ne, bool)
    ignore = np.zeros((nv, ne), bool)
    ign_none = True
    # Signals switching to red: drivers too close to stop comfortably go through (latched).
    turns_on = np.zeros_like(scr.active)
    turns_on[1:] = scr.active[1:] & ~scr.active[:-1]
    on_steps = set(np.flatnonzero(turns_on.any(axis=1)).tolist())
    has_speed = ~np.isnan(speed.v_target)
    speed_any = has_speed.any(axis=1)
    hist_len = int(veh.delay_steps.max()) + 1
    a_hist = np.zeros((hist_len, nv))
    out_s = np.empty((T, nv))
    out_d = np.empty((T, nv))
    out_v = np.empty((T, nv))
    out_lane = np.empty((T, nv), np.int64)
    fired: dict[int, int] = {}
    pending = list(cut_ins)

    for t in range(T):
        out_s[t], out_d[t], out_v[t], out_lane[t] = s, d, v, lane
        if t == T - 1:
            break
        e_s[:nv], e_s[nv:] = s, scr.s[t]
        e_d[:nv], e_d[nv:] = d, scr.d[t]
        e_vl[:nv], e_vl[nv:] = dirv * v, scr.v_long[t]
        e_dd[:nv], e_dd[nv:] = d_dot, scr.d_dot[t]
        e_act[nv:] = scr.active[t]
        fwd = (e_s[None, :] - s[:, None]) * dirv[:, None]
        if t in on_steps:
            new = np.flatnonzero(turns_on[t]) + nv
            committed = (fwd[:, new] - half_len[:, new]) < (v * v / (2 * 3.0))[:, None]
            ignore[:, new] |= committed
            ign_none = not ignore.any()
        valid_pair = (base_free if ign_none else base & ~ignore) & e_act

        # Leader: nearest entity ahead whose (anticipated) lateral span meets my corridor.
        d_tgt = lane_fill[road, lane, idx] + veh.d_offset
        lo_i = (np.minimum(d, d_tgt) - hw_lat)[:, None]
        hi_i = (np.maximum(d, d_tgt) + hw_lat)[:, None]
        step = e_dd * e_tau
        lo_j = np.minimum(e_d, e_d + step) - e_hw
        hi_j = np.maximum(e_d, e_d + step) + e_hw
        cand = valid_pair & (fwd > 0) & (lo_j < hi_i) & (hi_j > lo_i)
        # The expert looks further ahead in time at others' lateral motion.
        step *= tau_ego
        cand[0] = valid_pair[0] & (fwd[0] > 0) & (np.minimum(e_d, e_d + step) - e_hw < hi_i[0]) & \
            (np.maximum(e_d, e_d + step) + e_hw > lo_i[0])
        gap_m = np.where(cand, fwd - half_len, np.inf)
        jl = gap_m.argmin(axis=1)
        gap = gap_m[ar, jl]  # inf without a leader: the interaction term vanishes
        v_lead = np.maximum(e_vl[jl] * dirv, 0.0)
        v0e = np.minimum(veh.v0, caps[cap_row, idx])
        r2 = v / v0e
        r2 *= r2
        sstar = veh.s0 + np.maximum(0.0, v * veh.headway + v * (v - v_lead) / sqrt_ab)
        q = sstar / np.maximum(gap, 0.1)
        acc = veh.a_max * (1.0 - r2 * r2 - q * q)
        if speed_any[t]:
            m = has_speed[t]
            scripted = np.minimum(np.maximum(4.0 * (speed.v_target[t] - v), -speed.decel[t]), speed.accel[t])
            acc = np.where(m, np.minimum(acc, scripted), acc)

        # MOBIL: every few steps, for drivers free to decide.
        if t % mobil_every == 0:
            elig = veh.lc_enabled & (t - lc_t0 > lc_steps + cooldown) & (v > 4.0)
            if elig.any():
                best = np.zeros(nv)
                best_lane = lane.copy()
                for side, okm in ((1, left_ok), (-1, right_ok)):
                    ok = elig & okm[road, lane, idx]
                    if not ok.any():
                        continue
                    tl = np.clip(lane + side, 0, L - 1)
                    dT = lane_d[road, tl, idx] + veh.d_offset
                    lat = ((e_d[None, :] - e_hw[None, :]) < (dT + hw_i + 0.3)[:, None]) & \
                          ((e_d[None, :] + e_hw[None, :]) > (dT - hw_i - 0.3)[:, None]) & valid_pair
                    g_ahead = np.where(lat & (fwd > 0), fwd - half_len, np.inf)
                    g_behind = np.where(lat & (fwd <= 0) & is_veh_col[None, :], -fwd - half_len, np.inf)
                    jn = g_ahead.argmin(axis=1)
                    gn = g_ahead[ar, jn]
                    hn = np.isfinite(gn)
                    vn = np.where(hn, np.maximum(e_vl[jn] * dirv, 0.0), 0.0)
                    a_new = _idm(v, v0e, gn, vn, hn, veh.headway, veh.a_max, veh.b_comf, veh.s0)
                    jf = g_behind.argmin(axis=1)
                    gf = g_behind[ar, jf]
                    hf = np.isfinite(gf)
                    jf = np.where(hf, jf, 0)
                    af_new = _idm(v[jf], v0e[jf], gf, v, hf, veh.headway[jf], veh.a_max[jf], veh.b_comf[jf],
                                  veh.s0[jf])
                    af_old = acc[jf]
                    safe = (gn > veh.s0) & (~hf | ((gf > veh.s0[jf]) & (af_new > -3.0))) & (a_new > -3.0)
                    gain = a_new - acc + veh.politeness * np.where(hf, af_new - af_old, 0.0)
                    want = ok & safe & (gain > veh.lc_threshold) & (gain > best)
                    best = np.where(want, gain, best)
                    best_lane = np.where(want, tl, best_lane)
                wants = best_lane != lane
                hes_count = np.where(wants, hes_count + 1, 0)
                go = wants & (hes_count >= veh.hesitation)
                if go.any():
                    lc_from = np.where(go, lane, lc_from)
                    lane = np.where(go, best_lane, lane)
                    lc_t0 = np.where(go, t, lc_t0)
                    hes_count = np.where(go, 0, hes_count)

        # Triggered cut-ins (a handful of scalar checks per step).
        for ci in pending:
            k = ci.vehicle
            gap_k = dirv[k] * (s[k] - s[0]) - 0.5 * (veh.length[k] + veh.length[0])
            ready = t >= ci.earliest_step and gap_k >= ci.min_gap_m and dirv[k] * s[k] >= ci.min_s_m
            # Past the latest step it goes into any gap: ahead of the ego or well behind it.
            late = t >= ci.latest_step and (gap_k >= 1.0 or gap_k < -veh.length[0] - veh.length[k] - 5.0)
            if ready or late:
                ci.fired_step = t
                fired[k] = t
                lc_from[k], lane[k], lc_t0[k] = lane[k], ci.target_lane, t
                lc_steps[k] = max(1, int(round(ci.duration_s / dt)))
                a0 = t + ci.post_delay_steps
                speed.v_target[a0:a0 + ci.post_steps, k] = ci.post_speed_mps
                speed.decel[a0:a0 + ci.post_steps, k] = ci.post_decel_mps2
                speed.accel[a0:a0 + ci.post_steps, k] = 0.5
                has_speed[a0:a0 + ci.post_steps, k] = True
                speed_any[a0:a0 + ci.post_steps] = True
        if fired:
            pending = [ci for ci in pending if ci.fired_step < 0]

        # Reaction delay: apply the command decided delay_steps ago.
        a_hist[t % hist_len] = acc
        acc = a_hist[(t - veh.delay_steps) % hist_len, ar] if hist_len > 1 else acc
        acc = np.minimum(np.maximum(acc, -veh.b_max), a_cap)
        v_next = v + acc * dt
        stopping = v_next < 0.0
        ds = np.where(stopping, v * v / (2.0 * np.maximum(-acc, 1e-6)), 0.5 * (v + v_next) * dt)
        v = np.maximum(v_next, 0.0)
        s = s + dirv * ds
        idx = np.minimum(np.maximum((s * (1.0 / DS_M) + 0.5).astype(np.int64), 0), K - 1)

        # Lateral: minimum-jerk blend between the old and new lane centre.
        u = np.minimum((t + 1 - lc_t0) / lc_steps, 1.0)
        h = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
        d_to = lane_fill[road, lane, idx]
        d_from = lane_fill[road, lc_from, idx]
        d_new = d_from + (d_to - d_from) * h + veh.d_offset
        d_dot = (d_new - d) / dt
        d = d_new

    return SimResult(s=out_s, d=out_d, v=out_v, lane=out_lane, cut_in_steps=fired)
