"""The batched BEV-Warp environment: B = clips × rollouts, latched execution, events.

Per simulation step (0.1 s) and for all B environments at once (numpy, no per-env loop):
the ego state advances under the kinematic bicycle with the latched iLQR controls; the
logged agents replay; then collision (with at-fault attribution), off-road, TTC and
route progress are evaluated. The planner is asked only where the latched controls are
used up: every ``h_reuse`` steps, or earlier when asynchronous termination is on
(``replan_ttc_s``) and the committed plan's own TTC falls under the threshold.
Observations there are the reference BEV warped by ``P_t⁻¹ · P_ref_t`` plus exactly
transformed vector inputs (:func:`observe_at`: a decision is re-observed from its
clip, step, pose and motion alone, so observations are never stored). The other agents
replay the log or react (``agents="idm"``, see :mod:`rad2cli.sim.agents`).

Driving loop::

    env = BEVWarpEnv(scene, scene_idx, EnvConfig(h_reuse=8))
    while not env.done.all():
        idx = env.plan_indices()
        if len(idx):
            obs = env.observe(idx)
            traj = planner(...)                # (len(idx), Tp, 2) ego frame
            env.commit(idx, traj)
        env.advance()
    result = env.result()
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from rad2cli.geometry import to_world, wrap_angle
from rad2cli.errors import Rad2InputError
from rad2cli.sim import defaults, dynamics, ilqr
from rad2cli.sim.agents import AGENT_MODES, IDMConfig, make_agents
from rad2cli.sim.bev import BEVProvider, RasterProvider
from rad2cli.sim.bev_providers import reference_rows
from rad2cli.sim.collision import ahead_of_rear_axle, at_fault, boxes_overlap, time_to_collision
from rad2cli.sim.observation import build_observation, logged_future
from rad2cli.sim.reference import reference_from_waypoints
from rad2cli.sim.scene import SceneBatch, ego_motion_from_log
from rad2cli.sim.types import BEVConfig, Observation, ObsConfig, PlanConfig
from rad2cli.sim.warp import relative_transform, warp


DEFAULT_H_REUSE = defaults.H_REUSE


@dataclass(frozen=True)
class EnvConfig:
    """Closed-loop simulation settings."""

    h_reuse: int = DEFAULT_H_REUSE
    """Steps (0.1 s each) a chosen trajectory's iLQR controls are executed before replanning."""
    t_max_s: float = 3.0
    """TTC horizon T_max (s); TTC is capped there. The reward's T_max too."""
    replan_ttc_s: float | None = None
    """Asynchronous termination: replan before the latched interval ends when the TTC of
    the committed plan (its remaining iLQR rollout against the agents' future) falls under
    this (s). None: off."""
    agents: str = defaults.AGENTS
    """Other road users: "log" (replay) or "idm" (reactive vehicles, see sim.agents)."""
    idm: IDMConfig = field(default_factory=IDMConfig)
    max_steps: int | None = None
    """Stop rollouts after this many steps (None: at the clip's end)."""
    terminate_on_collision: bool = True
    """End a rollout at its first collision."""
    ttc_front: bool = False
    """Also record ``ttc_front``: the TTC against agents not behind the ego's rear axle,
    0 on an at-fault collision step (for rewards that do not blame the ego for being
    followed; the metrics always use ``ttc``)."""
    stopped_speed_mps: float = 0.5
    """Below this speed the ego counts as stopped (fault attribution)."""
    vehicle: dynamics.VehicleParams = field(default_factory=dynamics.VehicleParams)
    tracker: ilqr.ILQRConfig = field(default_factory=ilqr.ILQRConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)
    obs: ObsConfig = field(default_factory=ObsConfig)
    bev: BEVConfig = field(default_factory=BEVConfig)

    def __post_init__(self):
        if not isinstance(self.h_reuse, int) or not 1 <= self.h_reuse <= self.tracker.horizon_steps:
            raise Rad2InputError(f"h_reuse (--h-reuse) must be in 1..{self.tracker.horizon_steps} (the tracker's horizon), "
                                 f"got {self.h_reuse}", field="h_reuse")
        if not self.t_max_s > 0:
            raise Rad2InputError("t_max_s must be positive", field="t_max_s")
        if self.replan_ttc_s is not None and not 0 < self.replan_ttc_s <= self.t_max_s:
            raise Rad2InputError(f"replan_ttc_s (--replan-ttc) must be in (0, {self.t_max_s}] s, got {self.replan_ttc_s}",
                                 field="replan_ttc")
        if self.agents not in AGENT_MODES:
            raise Rad2InputError(f"agents (--agents) must be one of {', '.join(AGENT_MODES)}, not {self.agents!r}", field="agents")
        if self.max_steps is not None and self.max_steps < 1:
            raise Rad2InputError("max_steps must be at least 1", field="max_steps")


@dataclass
class RolloutResult:
    """The rollout record: per-environment outcome and per-step events.

    B environments, T = the longest clip's steps (absolute clip steps; NaN / False
    outside each rollout). Per environment (B,): scene_idx, start step, steps simulated,
    collided, at_fault, collision_step (−1: none), off_road, min_ttc (over steps after the
    start, 0 when collided), progress / expert_progress (m along the route over the
    steps simulated), decisions (all) and replans (those taken early by asynchronous
    termination). Per step (B, T): ttc (s, capped at t_max_s; includes the start step),
    step_mask (True for the steps the policy drove: start < t ≤ last), step_collided,
    step_off_road, step_progress / step_expert_progress (m since the start); step_state
    (B, T, 4) the simulated ego x, y, yaw, v (NaN outside the rollout: start ≤ t ≤ last).
    ``decision_log`` (:class:`rad2cli.sim.decisions.DecisionLog`) is filled by the
    rollout driver.
    """

    scene_idx: np.ndarray
    steps: np.ndarray
    collided: np.ndarray
    at_fault: np.ndarray
    collision_step: np.ndarray
    off_road: np.ndarray
    min_ttc: np.ndarray
    ttc: np.ndarray
    progress: np.ndarray
    expert_progress: np.ndarray
    decisions: np.ndarray
    start: np.ndarray | None = None
    replans: np.ndarray | None = None
    t_max_s: float = 3.0
    step_mask: np.ndarray | None = None
    step_collided: np.ndarray | None = None
    step_off_road: np.ndarray | None = None
    step_progress: np.ndarray | None = None
    step_expert_progress: np.ndarray | None = None
    ttc_front: np.ndarray | None = None
    """(B, T) TTC against agents ahead of the rear axle (``EnvConfig.ttc_front``), else None."""
    step_state: np.ndarray | None = None
    decision_log: object | None = None

    @property
    def num_envs(self) -> int:
        return len(self.scene_idx)


def warped_reference(scene: SceneBatch, provider: BEVProvider, scene_idx, step, pose) -> np.ndarray:
    """Stored-dtype reference features of clips scene_idx (B,) at steps (B,) warped to the
    simulated poses (B, 3) (read from the provider's cache where they lie)."""
    ref = reference_rows(provider, scene, scene_idx, step)
    T_rel = relative_transform(pose, scene.ego_log[scene_idx, step])
    return warp(ref, T_rel, provider.config, border=provider.border_for(ref[0].dtype))


def observe_at(scene: SceneBatch, provider: BEVProvider, scene_idx, step, pose, motion, obs_cfg: ObsConfig,
               agents=None, agent_rows=None, bev: np.ndarray | None = None, agent_obs=None) -> Observation:
    """Observation (B environments) at clip steps ``step`` from simulated poses (B, 3) and
    motions (B, 3): the reference BEV warped by ``P⁻¹ · P_ref`` plus the vector inputs.
    A pure function of its arguments, so a recorded decision re-observes bit for bit
    (with reactive agents, from the agent inputs its log recorded: ``agent_obs``, see
    :class:`~rad2cli.sim.decisions.DecisionLog`)."""
    scene_idx = np.asarray(scene_idx, np.int64)
    step = np.asarray(step, np.int64)
    pose = np.asarray(pose, np.float64)
    if bev is None:
        bev = warped_reference(scene, provider, scene_idx, step, pose)
    feats = torch.from_numpy(np.ascontiguousarray(provider.decode(bev), dtype=np.float32))
    return build_observation(scene, scene_idx, step, pose, motion, feats, obs_cfg, agents, agent_rows, agent_obs)


def _first_overlap_s(ego_boxes: np.ndarray, agent_boxes: np.ndarray, valid: np.ndarray, dt_s: float,
                     t_max_s: float) -> np.ndarray:
    """First k·dt (B,) at which ego boxes (B, L, 5) meet valid agent boxes (B, N, L, 5) over the
    L look-ahead steps; t_max when never."""
    L = ego_boxes.shape[1]
    hit = (boxes_overlap(ego_boxes[:, None], agent_boxes[:, :, :L]) & valid[:, :, :L]).any(1)
    first = np.where(hit.any(1), np.argmax(hit, 1), L)
    return np.minimum(np.round(first * dt_s, 9), t_max_s)


class BEVWarpEnv:
    """B environments over the clips of ``scene``; env b replays clip ``scene_idx[b]``.

    ``self.scene_idx`` (B,) holds those clip (scene) indices; the ``idx`` / ``a`` arguments
    of the methods are environment indices into 0..B−1. Shapes: P = len(idx), the
    environments asked (planned) at this decision; A = the running environments stepped;
    L = the TTC look-ahead steps, round(t_max_s / dt) + 1.
    """

    def __init__(self, scene: SceneBatch, scene_idx, cfg: EnvConfig = EnvConfig(),
                 provider: BEVProvider | None = None, start_step: int | np.ndarray = 0,
                 ego_pose: np.ndarray | None = None, ego_motion: np.ndarray | None = None):
        """``ego_pose`` (B, 3) x, y, yaw and ``ego_motion`` (B, 3) speed, acceleration, yaw
        rate, as a :class:`~rad2cli.sim.decisions.DecisionLog` records them: start from
        these instead of the log at ``start_step`` (a branch from a recorded decision,
        :mod:`rad2cli.rl.branch`); both or neither."""
        if (ego_pose is None) != (ego_motion is None):
            raise ValueError("give ego_pose and ego_motion together")
        self.scene = scene
        self.cfg = cfg
        self.provider = provider if provider is not None else RasterProvider(cfg.bev)
        self.scene_idx = np.asarray(scene_idx, dtype=np.int64)
        if len(self.scene_idx) == 0:
            raise ValueError("no environments to simulate")
        B = len(self.scene_idx)
        self.B = B
        self.start = np.broadcast_to(np.asarray(start_step, np.int64), (B,)).copy()
        T = scene.num_steps[self.scene_idx]
        self.end = T - 1 if cfg.max_steps is None else np.minimum(T - 1, self.start + cfg.max_steps)
        if np.any(self.start >= self.end):
            raise ValueError("start step must lie before each clip's last step")
        self.t = self.start.copy()
        log = scene.ego_log[self.scene_idx, self.start]
        v0 = scene.ego_speed_log[self.scene_idx, self.start]
        self.state = np.concatenate([log, v0[:, None]], 1)  # (B, 4) x, y, yaw, v
        if ego_pose is not None:
            self.state = np.concatenate([np.asarray(ego_pose, np.float64).reshape(B, 3),
                                         np.asarray(ego_motion, np.float64).reshape(B, 3)[:, :1]], 1)
        self.prev_control = np.zeros((B, 2))
        # the logged motion at the start, as pretraining observations see it
        motion = ego_motion_from_log(scene, self.scene_idx, self.start) if ego_motion is None else \
            np.asarray(ego_motion, np.float64).reshape(B, 3)
        self.accel = motion[:, 1].copy()
        self.yaw_rate = motion[:, 2].copy()
        self.controls = np.zeros((B, cfg.tracker.horizon_steps, 2))
        self.plan_states = np.zeros((B, cfg.tracker.horizon_steps + 1, 4))  # committed plan's rollout
        self.k = np.full(B, cfg.h_reuse, dtype=np.int64)  # index into latched controls
        self.done = np.zeros(B, bool)
        Tm = int(scene.num_steps.max())
        self.agents = make_agents(cfg.agents, scene, self.scene_idx, self.start, cfg.idm)
        self.ttc = np.full((B, Tm), np.nan)
        self.ttc_front = np.full((B, Tm), np.nan) if cfg.ttc_front else None
        self.step_collided = np.zeros((B, Tm), bool)
        self.step_off_road = np.zeros((B, Tm), bool)
        self.step_progress = np.full((B, Tm), np.nan)
        self.step_expert_progress = np.full((B, Tm), np.nan)
        self.step_state = np.full((B, Tm, 4), np.nan)
        self.replans = np.zeros(B, np.int64)
        self.cut_short = np.zeros(B, bool)  # latched interval ended early (asynchronous termination)
        self.collided = np.zeros(B, bool)
        self.fault = np.zeros(B, bool)
        self.collision_step = np.full(B, -1, np.int64)
        self.off_road = np.zeros(B, bool)
        self.decisions = np.zeros(B, np.int64)
        self.s0 = self._route_s(self.state[:, :2])
        self.s_ref0 = self._route_s(log[:, :2])
        self.s_now = self.s0.copy()
        self.s_ref = self.s_ref0.copy()
        self._events()

    @property
    def idx(self) -> np.ndarray:
        """Deprecated alias of :attr:`scene_idx` (read-only; the name collided with the
        environment-index ``idx`` arguments). Use ``scene_idx``."""
        return self.scene_idx

    # -- planning interface -------------------------------------------------------
    def plan_indices(self) -> np.ndarray:
        """Environments that need a new trajectory before the next step."""
        return np.flatnonzero(~self.done & (self.k >= self.cfg.h_reuse))

    def ego_motion(self, idx) -> np.ndarray:
        """(P, 3) speed (m/s), acceleration (m/s²), yaw rate (rad/s) of environments idx (P,)."""
        return np.stack([self.state[idx, 3], self.accel[idx], self.yaw_rate[idx]], -1)

    def reference_bev(self, idx) -> np.ndarray:
        return self.provider.reference(self.scene, self.scene_idx[idx], self.t[idx])

    def warped_bev(self, idx) -> np.ndarray:
        """(P, C, H, W) stored-dtype features warped to the simulated poses of environments idx (P,)."""
        return warped_reference(self.scene, self.provider, self.scene_idx[idx], self.t[idx], self.state[idx, :3])

    def observe(self, idx, bev: np.ndarray | None = None) -> Observation:
        """Observation of environments ``idx`` at their current step (``bev``: already warped features)."""
        idx = np.asarray(idx, np.int64)
        tracks, rows = self.agents.tracks() if self.agents.reactive else (None, None)
        return observe_at(self.scene, self.provider, self.scene_idx[idx], self.t[idx], self.state[idx, :3],
                          self.ego_motion(idx), self.cfg.obs, tracks, None if rows is None else rows[idx], bev=bev)

    def logged_future(self, idx) -> tuple[np.ndarray, np.ndarray]:
        """(P, Tp, 2) logged ego waypoints in the current simulated ego frame, and mask (P, Tp)."""
        idx = np.asarray(idx, np.int64)
        traj, mask = logged_future(self.scene, self.scene_idx[idx], self.t[idx], self.state[idx, :3], self.cfg.plan)
        return traj.numpy().astype(np.float64), mask.numpy()

    def commit(self, idx, traj_ego: np.ndarray) -> None:
        """Latch trajectories (P, Tp, 2) (ego frame at decision time) for environments idx (P,)."""
        idx = np.asarray(idx, np.int64)
        traj_ego = np.asarray(traj_ego, np.float64)
        Tp = self.cfg.plan.num_waypoints
        if traj_ego.shape != (len(idx), Tp, 2):
            raise ValueError(f"trajectories have shape {traj_ego.shape}, expected {(len(idx), Tp, 2)}")
        if not np.all(np.isfinite(traj_ego)):
            raise ValueError("trajectories contain NaN or infinite values")
        if np.any(self.done[idx]):
            raise ValueError("cannot commit a trajectory to a finished environment")
        world = to_world(traj_ego, self.state[idx, :3])
        ref = reference_from_waypoints(self.state[idx], world, self.cfg.plan.waypoint_dt_s,
                                            self.cfg.vehicle.dt_s, self.cfg.tracker.horizon_steps)
        warm = ilqr.shift_controls(self.controls[idx], self.k[idx])  # the rest of the latched plan
        self.controls[idx] = ilqr.track(self.state[idx], ref, self.cfg.vehicle, self.cfg.tracker,
                                        prev_control=self.prev_control[idx], warm_start=warm)
        if self.cfg.replan_ttc_s is not None:
            self.plan_states[idx] = dynamics.rollout(self.state[idx], self.controls[idx], self.cfg.vehicle,
                                                     prev_steer=self.prev_control[idx, 1])
        self.k[idx] = 0
        self.cut_short[idx] = False
        self.decisions[idx] += 1

    # -- stepping --------------------------------------------------------------------
    def advance(self) -> np.ndarray:
        """One 0.1 s step for every running environment; returns the (B,) mask stepped."""
        act = ~self.done
        if np.any(act & (self.k >= self.cfg.h_reuse)):
            raise RuntimeError("some environments need a trajectory (plan_indices) before advancing")
        a = np.flatnonzero(act)
        self.agents.step(a, self.t[a], self.state[a], self.scene.ego_log[self.scene_idx[a], self.t[a]],
                         self.scene.ego_size[self.scene_idx[a]], self.scene.ego_speed_log[self.scene_idx[a], self.t[a]])
        u = self.controls[a, self.k[a]]
        new = dynamics.step(self.state[a], u, self.cfg.vehicle)
        dt = self.cfg.vehicle.dt_s
        self.accel[a] = (new[:, 3] - self.state[a, 3]) / dt
        self.yaw_rate[a] = wrap_angle(new[:, 2] - self.state[a, 2]) / dt
        self.state[a] = new
        self.prev_control[a] = u
        self.k[a] += 1
        self.t[a] += 1
        self._events(a)
        if self.cfg.replan_ttc_s is not None:
            self._asynchronous_termination(a)
        return act

    def _asynchronous_termination(self, a: np.ndarray) -> None:
        """Cut the latched interval short where the committed plan's TTC is under the threshold."""
        a = a[~self.done[a] & (self.k[a] < self.cfg.h_reuse)]
        if len(a) == 0:
            return
        dt = self.scene.dt
        L = int(round(self.cfg.t_max_s / dt)) + 1
        H = self.plan_states.shape[1]
        jj = self.k[a][:, None] + np.arange(L)[None]  # plan states from now on
        st = self.plan_states[a[:, None], np.minimum(jj, H - 1)].copy()  # (A, L, 4)
        # past the plan's end the vehicle does not stop: it goes on at the last speed and heading
        over = np.maximum(jj - (H - 1), 0) * dt * st[..., 3]
        st[..., 0] += over * np.cos(st[..., 2])
        st[..., 1] += over * np.sin(st[..., 2])
        size = self.scene.ego_size[self.scene_idx[a]]
        ego = np.concatenate([st[..., :3], np.broadcast_to(size[:, None], st.shape[:2] + (2,))], -1)
        fbox, fvalid = self.agents.future(a, self.t[a], L)
        ttc = _first_overlap_s(ego, fbox, fvalid, dt, self.cfg.t_max_s)
        cut = a[ttc < self.cfg.replan_ttc_s]
        self.k[cut] = self.cfg.h_reuse
        self.cut_short[cut] = True
        self.replans[cut] += 1

    def _route_s(self, xy: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        idx = np.arange(self.B) if idx is None else idx
        return self.scene.route_projection(self.scene_idx[idx], xy)[0]

    def _events(self, a: np.ndarray | None = None) -> None:
        a = np.arange(self.B) if a is None else a
        if len(a) == 0:
            return
        sc = self.scene
        s, t = self.scene_idx[a], self.t[a]
        ego = self.state[a]
        size = sc.ego_size[s]
        ego_box = np.concatenate([ego[:, :3], size], 1)  # (A, 5)
        ag_pose, ag_vel, ag_valid = self.agents.now(a, t)  # (A, N, ·)
        ag_box = np.concatenate([ag_pose, sc.agent_size[s]], -1)  # (A, N, 5)
        hit = boxes_overlap(ego_box[:, None], ag_box) & ag_valid  # (A, N)
        any_hit = hit.any(1)
        fault = np.zeros(len(a), bool)
        if any_hit.any():
            fault = at_fault(ego, ag_box, ag_vel, hit, stopped_speed_mps=self.cfg.stopped_speed_mps).any(1)
            new = any_hit & ~self.collided[a]
            self.collision_step[a[new]] = t[new]
            self.fault[a] |= fault
            self.collided[a] |= any_hit
        self.step_collided[a, t] = any_hit
        self.step_state[a, t] = ego
        # TTC against the agents over the next T_max seconds
        dt = sc.dt
        L = int(round(self.cfg.t_max_s / dt)) + 1
        fbox, fvalid = self.agents.future(a, t, L)
        if self.cfg.ttc_front:
            front = ahead_of_rear_axle(ego, ag_pose[..., :2])
            ttc, ttc_f = time_to_collision(ego, self.yaw_rate[a], size, fbox, fvalid, dt_s=dt,
                                           t_max_s=self.cfg.t_max_s, subset=front)
            self.ttc_front[a, t] = np.where(fault, 0.0, ttc_f)
        else:
            ttc = time_to_collision(ego, self.yaw_rate[a], size, fbox, fvalid, dt_s=dt, t_max_s=self.cfg.t_max_s)
        ttc = np.where(any_hit, 0.0, ttc)
        self.ttc[a, t] = ttc
        on = sc.on_drivable(s, ego[:, :2])
        self.off_road[a] |= ~on
        self.step_off_road[a, t] = ~on
        # the simulated and the logged pose in one projection (the same numbers as two)
        arc = sc.route_projection(s, np.stack([ego[:, :2], sc.ego_log[s, t, :2]], 1))[0]
        self.s_now[a], self.s_ref[a] = arc[:, 0], arc[:, 1]
        self.step_progress[a, t] = self.s_now[a] - self.s0[a]
        self.step_expert_progress[a, t] = self.s_ref[a] - self.s_ref0[a]
        finished = t >= self.end[a]
        if self.cfg.terminate_on_collision:
            finished |= self.collided[a]
        self.done[a] |= finished

    # -- results -----------------------------------------------------------------------
    @property
    def progress(self) -> np.ndarray:
        return self.s_now - self.s0

    @property
    def expert_progress(self) -> np.ndarray:
        return self.s_ref - self.s_ref0

    def result(self) -> RolloutResult:
        Tm = self.ttc.shape[1]
        steps = np.arange(Tm)[None]
        mask = (steps > self.start[:, None]) & (steps <= self.t[:, None])
        min_ttc = np.where(mask & ~np.isnan(self.ttc), self.ttc, np.inf).min(1)
        min_ttc = np.where(self.collided, 0.0, np.minimum(min_ttc, self.cfg.t_max_s))
        return RolloutResult(
            scene_idx=self.scene_idx.copy(), steps=self.t - self.start, collided=self.collided.copy(),
            at_fault=self.fault.copy(), collision_step=self.collision_step.copy(), off_road=self.off_road.copy(),
            min_ttc=min_ttc, ttc=self.ttc.copy(), progress=self.progress.copy(),
            expert_progress=self.expert_progress.copy(), decisions=self.decisions.copy(),
            start=self.start.copy(), replans=self.replans.copy(), t_max_s=self.cfg.t_max_s, step_mask=mask,
            step_collided=self.step_collided.copy(), step_off_road=self.step_off_road.copy(),
            step_progress=self.step_progress.copy(), step_expert_progress=self.step_expert_progress.copy(),
            ttc_front=None if self.ttc_front is None else self.ttc_front.copy(), step_state=self.step_state.copy(),
        )
