"""The other road users of a closed-loop rollout: log replay, or reactive IDM vehicles.

Both kinds serve the environment the same three things for B environments, N agents:
``now(rows, t)`` (poses, velocities, validity at step t), ``future(rows, t, K)`` (boxes
over the next L = ``K`` look-ahead steps, what TTC is measured against) and ``tracks()``
(the full arrays the observation reads the agents' history from). ``rows`` are R
environment indices (into 0..B−1); ``scene_idx`` (B,) holds each environment's clip.

- ``LogAgents`` (``--agents log``, the paper's BEV-Warp): every agent replays its log.
- ``IDMAgents`` (``--agents idm``, after nuPlan's reactive agents): vehicles drive along
  their own logged path; pedestrians, cyclists and static objects replay. A vehicle
  replays its log exactly as long as nothing in front of it is closer than it was in
  the log. Otherwise it brakes by the *difference* of two IDM interaction terms, one
  for the simulated scene and one for the logged scene with the same leader:

      a_int(g, v, v_l) = a_max · (1 − (s*(v, v_l) / g)²),
      s*(v, v_l) = s0 + max(0, v·T + v·(v − v_l) / (2·sqrt(a_max·b))),
      a = clip(k_v·(v_des − v) + min(0, a_int(sim) − a_int(log)), −b_max, a_max),

  so logged gaps that are tighter than IDM's own taste never make it brake (the log
  already holds those interactions): only the ego (or a vehicle that has itself fallen
  behind its log) coming closer than in the log does. ``v_des`` is the logged speed
  plus a catch-up term ``k_lag · lag`` (capped), so a vehicle that braked returns to
  its logged schedule; it is never ahead of it. The leader is the nearest object (ego
  or agent) ahead in the vehicle's lane, judged in its own frame: longitudinal offset
  in (0, lookahead], lateral offset under the half widths plus a margin.

The reference BEV raster still shows the logged agents (BEV-Warp warps logged
features); the vector agent inputs and all events (collision, TTC, fault) use the
simulated agents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rad2cli.sim.scene import SceneBatch
from rad2cli.sim.idm_kernel import at_arc
from rad2cli.sim.ttc_kernel import log_future
from rad2cli.sim.types import AGENT_KINDS

AGENT_MODES = ("log", "idm")
_VEHICLE = AGENT_KINDS.index("vehicle")


@dataclass(frozen=True)
class IDMConfig:
    """Reactive (IDM) agents."""

    accel_max_mps2: float = 2.0
    """IDM maximum acceleration a_max (m/s²)."""
    decel_comfort_mps2: float = 3.0
    """IDM comfortable deceleration b (m/s²)."""
    max_brake_mps2: float = 8.0
    """Hardest braking b_max (m/s²)."""
    headway_s: float = 1.0
    """IDM time headway T (s)."""
    min_gap_m: float = 1.0
    """IDM standstill gap s0 (m, bumper to bumper)."""
    lane_margin_m: float = 0.5
    """An object is in a vehicle's lane when its lateral offset is under the half widths plus this (m)."""
    lookahead_m: float = 60.0
    """Leaders farther ahead than this are ignored (m)."""
    speed_gain_per_s: float = 1.0
    """k_v: how fast a vehicle's speed follows its desired speed (1/s)."""
    lag_gain_per_s: float = 0.3
    """k_lag: catch-up speed per metre behind the logged schedule (1/s)."""
    max_catch_up_mps: float = 3.0
    """Cap of the catch-up speed (m/s)."""

    def __post_init__(self):
        for name in ("accel_max_mps2", "decel_comfort_mps2", "max_brake_mps2", "headway_s", "lookahead_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"IDMConfig.{name} must be positive")


@dataclass
class AgentTracks:
    """Agent arrays the observation reads, first axis indexed by ``rows``.

    pose (R, N, T, 3) world x, y, yaw; vel (R, N, T, 2) world vx, vy; valid (R, N, T);
    size (R, N, 2) length, width; kind (R, N) into AGENT_KINDS.
    """

    pose: np.ndarray
    vel: np.ndarray
    valid: np.ndarray
    size: np.ndarray
    kind: np.ndarray


def _future_steps(scene: SceneBatch, s: np.ndarray, t: np.ndarray, L: int):
    """Clamped step indices (R, L) from t (R,) over L look-ahead steps, and the in-clip mask (R, L)."""
    fut = t[:, None] + np.arange(L)[None]
    in_clip = fut <= (scene.num_steps[s] - 1)[:, None]
    return np.minimum(fut, scene.agent_pose.shape[2] - 1), in_clip


class LogAgents:
    """Every agent replays its log (non-reactive)."""

    reactive = False

    def __init__(self, scene: SceneBatch, scene_idx: np.ndarray):
        self.scene, self.scene_idx = scene, np.asarray(scene_idx, np.int64)

    def now(self, rows: np.ndarray, t: np.ndarray):
        """pose (R, N, 3), vel (R, N, 2), valid (R, N) of environments ``rows`` (R,) at steps t (R,)."""
        sc, s = self.scene, self.scene_idx[rows]
        return sc.agent_pose[s, :, t], sc.agent_vel[s, :, t], sc.agent_valid[s, :, t]

    def future(self, rows: np.ndarray, t: np.ndarray, K: int):
        """Boxes (R, N, L, 5) at t..t+L−1 (L = ``K`` look-ahead steps) and validity (R, N, L)."""
        sc, s = self.scene, self.scene_idx[rows]
        futc, in_clip = _future_steps(sc, s, t, K)
        c = np.ascontiguousarray
        return log_future(c(sc.agent_pose), c(sc.agent_size), c(sc.agent_valid), c(s), c(futc), c(in_clip))

    def tracks(self) -> tuple[AgentTracks, np.ndarray]:
        """The arrays and the row of each environment in them."""
        sc = self.scene
        return AgentTracks(sc.agent_pose, sc.agent_vel, sc.agent_valid, sc.agent_size, sc.agent_kind), self.scene_idx

    def step(self, env_rows, t, ego_state, ego_log_pose, ego_size, ego_log_speed) -> None:
        """Log replay: nothing to integrate."""


class IDMAgents:
    """Reactive vehicles (see the module docstring); B environments, each its own copy."""

    reactive = True

    def __init__(self, scene: SceneBatch, scene_idx: np.ndarray, start: np.ndarray, cfg: IDMConfig = IDMConfig()):
        self.scene, self.scene_idx, self.cfg = scene, np.asarray(scene_idx, np.int64), cfg
        s = self.scene_idx
        self.log_pose = scene.agent_pose[s]  # (B, N, T, 3) logged (a copy: fancy indexing)
        self.log_valid = scene.agent_valid[s]
        self.size = scene.agent_size[s]
        self.kind = scene.agent_kind[s]
        self.pose = self.log_pose.copy()  # simulated; steps after t are the log until simulated
        self.vel = scene.agent_vel[s].copy()
        self.valid = self.log_valid.copy()
        B, N, T = self.log_valid.shape
        # arc length along each agent's logged path (flat where the agent is absent or still)
        d = np.hypot(*np.moveaxis(np.diff(self.log_pose[..., :2], axis=2), -1, 0))  # (B, N, T-1)
        both = self.log_valid[..., 1:] & self.log_valid[..., :-1]
        self.s_log = np.concatenate([np.zeros((B, N, 1)), np.cumsum(np.where(both, d, 0.0), -1)], -1)
        self.v_log = np.concatenate([np.diff(self.s_log, axis=-1) / scene.dt, np.zeros((B, N, 1))], -1)
        self.s_top = self.s_log.max(axis=(1, 2), initial=0.0)  # (B,) each path table's largest arc length
        self.reactive_mask = (self.kind == _VEHICLE) & (self.log_valid.sum(-1) >= 2)
        t0 = np.asarray(start, np.int64)
        rows = np.arange(B)
        self.s = self.s_log[rows, :, t0].copy()  # (B, N) simulated arc position
        self.v = self.v_log[rows, :, t0].copy()
        self.lag = np.zeros((B, N))

    # -- views ---------------------------------------------------------------------
    def now(self, rows, t):
        return self.pose[rows, :, t], self.vel[rows, :, t], self.valid[rows, :, t]

    def future(self, rows, t, K):
        """Each vehicle continues its logged speed profile from where it is now (shapes as LogAgents.future)."""
        sc, s = self.scene, self.scene_idx[rows]
        futc, in_clip = _future_steps(sc, s, t, K)
        r2 = rows[:, None]
        ds = self.s_log[r2, :, futc] - self.s_log[rows, :, t][:, None, :]  # (R, L, N) logged arc ahead
        arc = self.s[rows][:, None, :] + np.maximum(ds, 0.0)
        xy, yaw = self._at_arc(rows, np.swapaxes(arc, 1, 2))  # (R, N, L, ·)
        fpose = np.concatenate([xy, yaw[..., None]], -1)
        logp = np.swapaxes(self.log_pose[r2, :, futc], 1, 2)
        react = self.reactive_mask[rows][:, :, None, None]
        fpose = np.where(react, fpose, logp)
        fsize = np.broadcast_to(self.size[rows][:, :, None, :], fpose.shape[:3] + (2,))
        fvalid = np.swapaxes(self.log_valid[r2, :, futc], 1, 2) & in_clip[:, None, :]
        return np.concatenate([fpose, fsize], -1), fvalid

    def tracks(self):
        return AgentTracks(self.pose, self.vel, self.valid, self.size, self.kind), np.arange(len(self.scene_idx))

    # -- dynamics --------------------------------------------------------------------
    def _at_arc(self, rows: np.ndarray, arc: np.ndarray):
        """Pose on the logged path of environments ``rows`` (R,) at arc lengths arc (R, N, Q):
        xy (R, N, Q, 2), yaw (R, N, Q), interpolated between logged steps."""
        c = np.ascontiguousarray
        return at_arc(c(self.s_log), c(self.s_top), c(self.log_pose), c(rows, dtype=np.int64), c(arc, dtype=np.float64))

    def _leaders(self, pose, speed, valid, size, ego_pose, ego_speed, ego_size):
        """Nearest object ahead in each agent's lane: (gap (B, N) m, inf when none; leader
        index (B, N) into agents + [ego]; leader speed along the follower's heading (B, N))."""
        c = self.cfg
        B, N = valid.shape
        obj_xy = np.concatenate([pose[..., :2], ego_pose[:, None, :2]], 1)  # (B, N+1, 2)
        obj_yaw = np.concatenate([pose[..., 2], ego_pose[:, None, 2]], 1)
        obj_v = np.concatenate([speed, ego_speed[:, None]], 1)
        obj_size = np.concatenate([size, ego_size[:, None]], 1)
        obj_ok = np.concatenate([valid, np.ones((B, 1), bool)], 1)
        cy, sy = np.cos(pose[..., 2]), np.sin(pose[..., 2])  # followers' headings (B, N)
        dx = obj_xy[:, None, :, 0] - pose[:, :, None, 0]  # (B, N, N+1)
        dy = obj_xy[:, None, :, 1] - pose[:, :, None, 1]
        lon = dx * cy[..., None] + dy * sy[..., None]
        lat = -dx * sy[..., None] + dy * cy[..., None]
        half_w = 0.5 * (size[:, :, None, 1] + obj_size[:, None, :, 1]) + c.lane_margin_m
        gap = lon - 0.5 * (size[:, :, None, 0] + obj_size[:, None, :, 0])
        ahead = (lon > 0) & (np.abs(lat) < half_w) & (lon <= c.lookahead_m) & obj_ok[:, None, :]
        ahead[:, np.arange(N), np.arange(N)] = False
        gap = np.where(ahead, gap, np.inf)
        lead = np.argmin(gap, -1)
        g = np.take_along_axis(gap, lead[..., None], -1)[..., 0]
        dyaw = np.take_along_axis(obj_yaw[:, None, :].repeat(N, 1), lead[..., None], -1)[..., 0] - pose[..., 2]
        vl = np.take_along_axis(obj_v[:, None, :].repeat(N, 1), lead[..., None], -1)[..., 0] * np.cos(dyaw)
        return g, lead, vl

    def _interaction(self, gap, v, v_lead):
        c = self.cfg
        s_star = c.min_gap_m + np.maximum(0.0, v * c.headway_s + v * (v - v_lead) / (2 * np.sqrt(c.accel_max_mps2 * c.decel_comfort_mps2)))
        with np.errstate(over="ignore", invalid="ignore"):
            a = c.accel_max_mps2 * (1.0 - (s_star / np.maximum(gap, 0.1)) ** 2)
        return np.where(np.isfinite(gap), a, c.accel_max_mps2)

    def step(self, env_rows: np.ndarray, t: np.ndarray, ego_state: np.ndarray, ego_log_pose: np.ndarray,
             ego_size: np.ndarray, ego_log_speed: np.ndarray) -> None:
        """Advance the agents of environments ``env_rows`` (R,) from step t (R,) to t + 1,
        given the ego's simulated state (R, 4) and logged pose (R, 3) / speed (R,) at t."""
        c, dt = self.cfg, self.scene.dt
        r = np.asarray(env_rows, np.int64)
        if len(r) == 0:
            return
        T = self.pose.shape[2]
        t1 = np.minimum(t + 1, T - 1)
        pose, valid = self.pose[r, :, t], self.valid[r, :, t]
        speed = self.v[r]
        size = self.size[r]
        g_sim, lead, vl_sim = self._leaders(pose, speed, valid, size, ego_state[:, :3], ego_state[:, 3], ego_size)
        lpose, lvalid = self.log_pose[r, :, t], self.log_valid[r, :, t]
        lspeed = self.v_log[r, :, t]
        # the logged gap to the *same* leader as in the simulated scene
        g_log_same = self._gap_to(lpose, lvalid, size, ego_log_pose, ego_size, lead)
        vl_log = np.take_along_axis(np.concatenate([lspeed, ego_log_speed[:, None]], 1), lead, 1)
        a_extra = np.minimum(0.0, self._interaction(g_sim, speed, vl_sim) - self._interaction(g_log_same, lspeed, vl_log))
        v_des = self.v_log[r, :, t] + np.minimum(c.lag_gain_per_s * self.lag[r], c.max_catch_up_mps)
        a = np.clip(c.speed_gain_per_s * (v_des - speed) + a_extra, -c.max_brake_mps2, c.accel_max_mps2)
        v_new = np.maximum(speed + a * dt, 0.0)
        s_new = self.s[r] + 0.5 * (speed + v_new) * dt
        s_log1 = self.s_log[r, :, t1]
        on_log = (self.lag[r] < 1e-6) & (a_extra >= 0.0)
        ahead = s_new >= s_log1
        snap = on_log | ahead  # replay the log exactly (never ahead of it)
        s_new = np.where(snap, s_log1, s_new)
        v_new = np.where(snap, self.v_log[r, :, t1], v_new)
        react = self.reactive_mask[r] & lvalid
        s_new = np.where(react, s_new, s_log1)
        v_new = np.where(react, v_new, self.v_log[r, :, t1])
        self.s[r], self.v[r] = s_new, v_new
        self.lag[r] = np.maximum(s_log1 - s_new, 0.0)
        xy, yaw = self._at_arc(r, s_new[..., None])
        new_pose = np.concatenate([xy[..., 0, :], yaw[..., 0, None]], -1)
        react1 = self.reactive_mask[r] & self.log_valid[r, :, t1]
        logged1 = self.log_pose[r, :, t1]
        new_pose = np.where(react1[..., None], new_pose, logged1)
        vel = np.stack([v_new * np.cos(new_pose[..., 2]), v_new * np.sin(new_pose[..., 2])], -1)
        vel = np.where(react1[..., None], vel, self.scene.agent_vel[self.scene_idx[r], :, t1])
        self.pose[r, :, t1] = new_pose
        self.vel[r, :, t1] = vel  # later steps still hold the log until simulated

    def _gap_to(self, pose, valid, size, ego_pose, ego_size, lead):
        """Bumper gap (B, N) from each agent to object ``lead`` (index into agents + [ego])
        in the given (logged) scene; inf when that object is not ahead in the lane."""
        c = self.cfg
        B, N = valid.shape
        obj_xy = np.concatenate([pose[..., :2], ego_pose[:, None, :2]], 1)
        obj_size = np.concatenate([size, ego_size[:, None]], 1)
        obj_ok = np.concatenate([valid, np.ones((B, 1), bool)], 1)
        oxy = np.take_along_axis(obj_xy, lead[..., None], 1)  # (B, N, 2)
        osz = np.take_along_axis(obj_size, lead[..., None], 1)
        ok = np.take_along_axis(obj_ok, lead, 1)
        cy, sy = np.cos(pose[..., 2]), np.sin(pose[..., 2])
        dx, dy = oxy[..., 0] - pose[..., 0], oxy[..., 1] - pose[..., 1]
        lon = dx * cy + dy * sy
        lat = -dx * sy + dy * cy
        inlane = (lon > 0) & (np.abs(lat) < 0.5 * (size[..., 1] + osz[..., 1]) + c.lane_margin_m) & ok
        return np.where(inlane, lon - 0.5 * (size[..., 0] + osz[..., 0]), np.inf)


def make_agents(mode: str, scene: SceneBatch, scene_idx: np.ndarray, start: np.ndarray, idm: IDMConfig = IDMConfig()):
    if mode == "log":
        return LogAgents(scene, scene_idx)
    if mode == "idm":
        return IDMAgents(scene, scene_idx, start, idm)
    raise ValueError(f"agents must be one of {AGENT_MODES}, not {mode!r}")
