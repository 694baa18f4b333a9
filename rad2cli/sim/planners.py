"""Baseline planners behind one interface: observation batch in, M candidates and scores out.

A planner's ``plan(obs, env, idx)`` returns candidates ``(P, M, Tp, 2)`` in each ego's
frame and scores ``(P, M)`` (higher is better) for the P environments ``idx`` of ``env``
planned at this decision (environment indices; ``env.scene_idx[idx]`` are their clips).
``obs`` may be None for planners with ``needs_observation = False`` (they read the
simulator's state directly), which spares the warp. ``rngs`` (one numpy Generator per
environment) is where a sampling planner draws its noise, so results do not depend on
batching.

- ``log_replay``: the logged future of the ego, re-expressed in the simulated frame.
- ``constant_velocity``: straight ahead at the current speed.
- ``pdm``: PDM-Closed-style rule planner: IDM speed fractions × lateral offsets on the
  route centreline; each proposal is simulated against constant-velocity forecasts of
  the agents and scored on collision, drivable area, time-to-collision, progress and
  comfort; the best-scored proposal is chosen. A red signal on the route ahead (and a
  yellow it can stop for comfortably) is a stationary leader at its stop line, as
  PDM-Closed adds the red lights' lane connectors on its route to the occupancy map its
  IDM proposals brake for (tuplan_garage ``PDMObservation.update``:
  ``_get_traffic_light_geometries(traffic_light_data, route_lane_dict)``); the state seen
  now is held over the horizon, as PDM does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rad2cli.errors import Rad2InputError
from rad2cli.geometry import to_local
from rad2cli.sim.collision import boxes_overlap
from rad2cli.sim.signals import CAUTION, STOP


class Planner(Protocol):
    name: str
    needs_observation: bool

    def plan(self, obs, env, idx: np.ndarray, rngs=None) -> tuple[np.ndarray, np.ndarray]:
        """Candidates (P, M, Tp, 2) ego frame and scores (P, M) for env indices idx (P,);
        rngs: one numpy Generator per environment of idx, for planners that sample."""
        ...


def _times(env) -> np.ndarray:
    p = env.cfg.plan
    return p.waypoint_dt_s * np.arange(1, p.num_waypoints + 1)


def extrapolate_invalid(traj: np.ndarray, mask: np.ndarray, first_step: np.ndarray | None = None) -> np.ndarray:
    """Fill waypoints past the last valid one (P, Tp, 2) by continuing its last step.

    first_step (P, 2): the step of a row with no valid waypoint (default: none, the row
    stays at the ego's origin)."""
    traj = traj.copy()
    P, Tp, _ = traj.shape
    nvalid = mask.sum(1)
    for n in np.unique(nvalid):  # at most Tp + 1 groups
        if n >= Tp:
            continue
        rows = np.flatnonzero(nvalid == n)
        last = traj[rows, n - 1] if n >= 1 else np.zeros((len(rows), 2))
        prev = traj[rows, n - 2] if n >= 2 else np.zeros((len(rows), 2))
        step = last - prev if n >= 1 or first_step is None else np.asarray(first_step, np.float64)[rows]
        for j in range(n, Tp):
            traj[rows, j] = last + step * (j - n + 1)
    return traj


class LogReplayPlanner:
    """The logged future (what the expert did next), one candidate."""

    name = "log_replay"
    needs_observation = False

    def plan(self, obs, env, idx, rngs=None):
        traj, mask = env.logged_future(idx)
        # within one waypoint interval of the clip's end no waypoint is logged: go on at the
        # current speed (staying at the origin would brake the expert to a stop)
        v = env.state[np.asarray(idx, np.int64), 3] * env.cfg.plan.waypoint_dt_s
        traj = extrapolate_invalid(traj, mask, np.stack([v, np.zeros_like(v)], -1))
        return traj[:, None], np.ones((len(idx), 1))


class ConstantVelocityPlanner:
    """Straight ahead at the current speed, one candidate."""

    name = "constant_velocity"
    needs_observation = False

    def plan(self, obs, env, idx, rngs=None):
        v = env.state[idx, 3]
        t = _times(env)
        traj = np.zeros((len(idx), len(t), 2))
        traj[..., 0] = v[:, None] * t[None]
        return traj[:, None], np.ones((len(idx), 1))


@dataclass(frozen=True)
class PDMConfig:
    """PDM-Closed proposal grid, IDM and scoring constants."""

    speed_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    """Target speeds as fractions of the speed limit."""
    lateral_offsets_m: tuple[float, ...] = (-1.0, 0.0, 1.0)
    """Lateral offsets from the route centreline (m, left positive)."""
    min_speed_limit_mps: float = 5.0
    """Floor of the speed limit (clips carry no limits: the logged ego's top speed is used)."""
    speed_spike_mps: float = 3.0
    """A logged speed this far above both its neighbours (30 m/s² at 10 Hz) is a glitch of
    the log (nuScenes scene-0655: 8.97, 19.1, 8.89 m/s), not the top speed: the speed
    limit takes the higher neighbour there."""
    idm_accel_mps2: float = 1.5
    idm_decel_mps2: float = 3.0
    idm_headway_s: float = 1.5
    idm_min_gap_m: float = 2.0
    max_brake_mps2: float = 8.0
    blend_m: float = 15.0
    """Distance over which a proposal moves from the current lateral offset to its own (m)."""
    lane_margin_m: float = 0.3
    """Extra lateral clearance when deciding an agent is in a proposal's lane (m)."""
    ttc_horizon_s: float = 1.0
    """A proposal fails the TTC check when its box, stretched this far ahead at its speed, hits a forecast agent."""
    comfort_accel_mps2: float = 4.0
    w_progress: float = 5.0
    w_ttc: float = 5.0
    w_comfort: float = 2.0
    signal_lateral_m: float = 1.9
    """A signal is on the route when its stop point lies this close to it (m), its lane along it."""
    caution_decel_mps2: float = 3.0
    """A yellow signal is stopped for when the ego can stop before its line within this (m/s²)."""


class PDMClosedPlanner:
    """PDM-Closed-style rule planner (vectorised over P environments × M proposals)."""

    name = "pdm"
    needs_observation = False

    def __init__(self, cfg: PDMConfig = PDMConfig()):
        self.cfg = cfg

    def plan(self, obs, env, idx, rngs=None):
        c = self.cfg
        sc = env.scene
        idx = np.asarray(idx, np.int64)
        P = len(idx)
        s_idx = env.scene_idx[idx]
        ego = env.state[idx]
        dt = env.cfg.vehicle.dt_s
        H = env.cfg.tracker.horizon_steps
        fr = np.asarray(c.speed_fractions)
        off = np.asarray(c.lateral_offsets_m)
        F, O = len(fr), len(off)
        M = F * O
        pf = np.repeat(fr, O)  # (M,) proposal speed fraction
        po = np.tile(off, F)  # (M,) proposal offset

        s0, lat0 = sc.route_projection(s_idx, ego[:, :2])
        v_limit = np.maximum(log_top_speed(sc.ego_speed_log[s_idx], c.speed_spike_mps), c.min_speed_limit_mps)
        agents = env.agents.now(idx, env.t[idx])  # (P, N, 3), (P, N, 2), (P, N): logged or reactive
        lead_gap, lead_v = _lead(c, sc, s_idx, ego, agents, s0, po)
        lead_gap, lead_v = _signal_leader(c, sc, s_idx, ego, env.t[idx], s0, lead_gap, lead_v)
        dist, speed, acc = _idm_profiles(c, ego[:, 3:4], pf, v_limit, lead_gap, lead_v, dt, H)
        xy, yaw = _paths(c, sc, s_idx, ego, s0, lat0, po, dist)
        score = _scores(c, sc, s_idx, ego, agents, xy, yaw, dist, speed, acc, dt)
        # waypoints at the plan's times, in the current ego frame
        wi = np.round(_times(env) / dt).astype(int) - 1
        cand = to_local(xy[:, :, wi].reshape(P, -1, 2), ego[:, :3]).reshape(P, M, len(wi), 2)
        return cand, score


def log_top_speed(speed: np.ndarray, spike_mps: float) -> np.ndarray:
    """Top logged speed (P,) of speed logs (P, T), a step more than ``spike_mps`` above both
    neighbours counting as the higher neighbour (a one-step glitch, not a speed driven)."""
    v = np.asarray(speed, np.float64)
    if v.shape[1] < 3:
        return v.max(1)
    prev, cur, nxt = v[:, :-2], v[:, 1:-1], v[:, 2:]
    spike = (cur - prev > spike_mps) & (cur - nxt > spike_mps)
    inner = np.where(spike, np.maximum(prev, nxt), cur)
    return np.maximum(np.maximum(v[:, 0], v[:, -1]), inner.max(1))


def _lead(c: PDMConfig, sc, s_idx, ego, agents, s0, po) -> tuple[np.ndarray, np.ndarray]:
    """Per proposal lane (P, M): the gap to the nearest agent ahead in it (m along the
    route, inf when none) and that agent's speed along the route (m/s, 0 when none)."""
    P = len(s_idx)
    ap, av, avalid = agents
    N = sc.agent_pose.shape[1]
    ego_l, ego_w = sc.ego_size[s_idx, 0], sc.ego_size[s_idx, 1]
    asize = sc.agent_size[s_idx]  # (P, N, 2)
    a_s, a_lat = sc.route_projection(np.repeat(s_idx, N), ap.reshape(-1, 3)[:, :2])
    a_s, a_lat = a_s.reshape(P, N), a_lat.reshape(P, N)
    _, a_head = sc.route_points(s_idx, a_s)
    a_vlong = av[..., 0] * np.cos(a_head) + av[..., 1] * np.sin(a_head)
    half = 0.5 * (asize[..., 1] + ego_w[:, None]) + c.lane_margin_m  # (P, N)
    in_lane = (np.abs(a_lat[:, :, None] - po[None, None, :]) < half[..., None]) & avalid[..., None]
    gap = a_s - s0[:, None] - 0.5 * (asize[..., 0] + ego_l[:, None])  # (P, N)
    ahead = in_lane & (gap[..., None] > -0.5 * ego_l[:, None, None])
    gaps = np.where(ahead, gap[..., None], np.inf)  # (P, N, M)
    lead = np.argmin(gaps, 1)  # (P, M)
    lead_gap = np.take_along_axis(gaps, lead[:, None], 1)[:, 0]
    lead_v = np.take_along_axis(np.broadcast_to(a_vlong[..., None], gaps.shape), lead[:, None], 1)[:, 0]
    lead_v = np.where(np.isfinite(lead_gap), np.maximum(lead_v, 0.0), 0.0)
    return lead_gap, lead_v


def _signal_leader(c: PDMConfig, sc, s_idx, ego, t, s0, lead_gap, lead_v) -> tuple[np.ndarray, np.ndarray]:
    """The lead (P, M) with the nearest signal to stop for ahead on the route put in as a
    stationary leader at its stop line: red where the ego can still stop (``max_brake_mps2``),
    yellow where it can stop comfortably (``caution_decel_mps2``). Gaps from the front bumper."""
    sig = sc.signals
    if sig is None or not sig.any:
        return lead_gap, lead_v
    K = sig.mask.shape[1]
    step = np.minimum(np.asarray(t, np.int64), sig.cls.shape[2] - 1)
    cls = sig.cls[s_idx[:, None], np.arange(K)[None], step[:, None]]  # (P, K)
    on = sig.along_route[s_idx] & (np.abs(sig.route_lat[s_idx]) <= c.signal_lateral_m)
    gap = sig.route_s[s_idx] - s0[:, None] - 0.5 * sc.ego_size[s_idx, 0:1]  # (P, K) m, front bumper to line
    need = ego[:, 3:4] ** 2 / (2.0 * np.maximum(gap, 1e-3))  # deceleration to stop at the line
    stop = on & (gap > 0) & (((cls == STOP) & (need <= c.max_brake_mps2))
                             | ((cls == CAUTION) & (need <= c.caution_decel_mps2)))
    g = np.where(stop, gap, np.inf).min(1)[:, None]  # (P, 1)
    closer = g < lead_gap
    return np.where(closer, g, lead_gap), np.where(closer, 0.0, lead_v)


def _idm_profiles(c: PDMConfig, v_now, pf, v_limit, lead_gap, lead_v, dt: float,
                  H: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IDM along each proposal's path from the ego's speed ``v_now`` (P, 1) behind a lead
    moving at constant speed: distance, speed and acceleration (P, M, H) at the dense steps."""
    P, M = lead_gap.shape
    v = np.repeat(v_now, M, 1)  # (P, M)
    v0 = np.maximum(pf[None] * v_limit[:, None], 0.1)
    d = np.zeros((P, M))
    dist = np.zeros((P, M, H))
    speed = np.zeros((P, M, H))
    acc = np.zeros((P, M, H))
    sqrt_ab = np.sqrt(c.idm_accel_mps2 * c.idm_decel_mps2)
    for k in range(H):  # sequential in time, vectorised over P × M
        g = lead_gap + lead_v * (k * dt) - d
        s_star = c.idm_min_gap_m + v * c.idm_headway_s + v * (v - lead_v) / (2 * sqrt_ab)
        inter = np.where(np.isfinite(g), (np.maximum(s_star, 0.0) / np.maximum(g, 0.1)) ** 2, 0.0)
        a = c.idm_accel_mps2 * (1 - (v / v0) ** 4 - inter)
        a = np.clip(a, -c.max_brake_mps2, c.idm_accel_mps2)
        v_new = np.maximum(v + a * dt, 0.0)
        d = d + 0.5 * (v + v_new) * dt
        v = v_new
        dist[..., k], speed[..., k], acc[..., k] = d, v, a
    return dist, speed, acc


def _paths(c: PDMConfig, sc, s_idx, ego, s0, lat0, po, dist) -> tuple[np.ndarray, np.ndarray]:
    """Proposal paths in the world: points (P, M, H, 2) along the route at ``dist``,
    blending from the current lateral offset to the proposal's, and their yaw (P, M, H)."""
    P, M, H = dist.shape
    arc = s0[:, None, None] + dist  # (P, M, H)
    w = np.clip(dist / c.blend_m, 0.0, 1.0)
    lat = lat0[:, None, None] + (po[None, :, None] - lat0[:, None, None]) * w
    pts, head = sc.route_points(s_idx, arc.reshape(P, -1))
    pts, head = pts.reshape(P, M, H, 2), head.reshape(P, M, H)
    nrm = np.stack([-np.sin(head), np.cos(head)], -1)
    xy = pts + lat[..., None] * nrm
    prev = np.concatenate([np.broadcast_to(ego[:, None, None, :2], (P, M, 1, 2)), xy[:, :, :-1]], 2)
    step = xy - prev
    moving = np.linalg.norm(step, axis=-1) > 1e-3
    yaw = np.where(moving, np.arctan2(step[..., 1], step[..., 0]), head)
    return xy, yaw


def _scores(c: PDMConfig, sc, s_idx, ego, agents, xy, yaw, dist, speed, acc, dt: float) -> np.ndarray:
    """Scores (P, M) of the proposals against constant-velocity forecasts of the agents:
    collision and drivable area veto, TTC, progress and comfort weigh."""
    P, M, H = dist.shape
    ap, av, avalid = agents
    ego_l, ego_w = sc.ego_size[s_idx, 0], sc.ego_size[s_idx, 1]
    asize = sc.agent_size[s_idx]  # (P, N, 2)
    # constant-velocity forecasts of the agents at the dense times
    tt = dt * np.arange(1, H + 1)
    fx = ap[..., 0:1] + av[..., 0:1] * tt  # (P, N, H)
    fy = ap[..., 1:2] + av[..., 1:2] * tt
    fyaw = np.broadcast_to(ap[..., 2:3], fx.shape)
    fbox = np.stack([fx, fy, fyaw, np.broadcast_to(asize[..., 0:1], fx.shape),
                     np.broadcast_to(asize[..., 1:2], fx.shape)], -1)  # (P, N, H, 5)
    # agents behind the ego now would only hit it from behind: not the planner's fault
    rel = to_local(ap[..., :2], ego[:, :3])  # (P, N, 2)
    relevant = avalid & (rel[..., 0] > -0.5 * ego_l[:, None])
    ebox = np.stack([xy[..., 0], xy[..., 1], yaw, np.broadcast_to(ego_l[:, None, None], yaw.shape),
                     np.broadcast_to(ego_w[:, None, None], yaw.shape)], -1)  # (P, M, H, 5)
    hit = boxes_overlap(ebox[:, :, None], fbox[:, None]) & relevant[:, None, :, None]  # (P, M, N, H)
    no_coll = ~hit.any((2, 3))
    # TTC proxy: the box stretched forward by the distance covered in ttc_horizon_s
    ext = speed * c.ttc_horizon_s
    sbox = ebox.copy()
    sbox[..., 0] += 0.5 * ext * np.cos(yaw)
    sbox[..., 1] += 0.5 * ext * np.sin(yaw)
    sbox[..., 3] += ext
    ttc_ok = ~(boxes_overlap(sbox[:, :, None], fbox[:, None]) & relevant[:, None, :, None]).any((2, 3))
    drivable = sc.paths_on_drivable(s_idx, ego[:, :2], xy)
    progress = dist[..., -1]
    best = progress.max(1, keepdims=True)
    prog = np.where(best > 0.5, progress / np.maximum(best, 1e-6), 1.0)
    comfort = (np.abs(acc) <= c.comfort_accel_mps2).all(2)
    wsum = c.w_progress + c.w_ttc + c.w_comfort
    return no_coll * drivable * (c.w_progress * prog + c.w_ttc * ttc_ok + c.w_comfort * comfort) / wsum


PLANNERS = {"log_replay": LogReplayPlanner, "constant_velocity": ConstantVelocityPlanner, "pdm": PDMClosedPlanner}


def make_planner(name: str) -> Planner:
    try:
        return PLANNERS[name]()
    except KeyError:
        raise Rad2InputError(f"unknown planner {name!r}; expected one of {sorted(PLANNERS)}", field="planner") from None
