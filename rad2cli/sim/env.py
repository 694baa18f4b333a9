"""The batched BEV-Warp environment: B = clips × rollouts, latched execution, events.

Per simulation step (0.1 s) and for all B environments at once (numpy, no per-env loop):
the ego state advances under the kinematic bicycle with the latched iLQR controls; the
logged agents replay; then collision (with at-fault attribution), off-road, TTC and
route progress are evaluated. The planner is asked only where the latched controls are
used up (``needs_plan``): every ``h_reuse`` steps. Observations there are the reference
BEV warped by ``P_t⁻¹ · P_ref_t`` plus exactly transformed vector inputs.

Driving loop::

    env = BEVWarpEnv(scene, scene_idx, EnvConfig(h_reuse=4))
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
from rad2cli.sim import dynamics, ilqr
from rad2cli.sim.bev import BEVProvider, RasterProvider
from rad2cli.sim.collision import at_fault, boxes_overlap, time_to_collision
from rad2cli.sim.observation import build_observation, logged_future
from rad2cli.sim.scene import SceneBatch, ego_motion_from_log
from rad2cli.sim.types import BEVConfig, Observation, ObsConfig, PlanConfig
from rad2cli.sim.warp import relative_transform, warp


@dataclass(frozen=True)
class EnvConfig:
    """Closed-loop simulation settings."""

    h_reuse: int = 4
    """Steps (0.1 s each) a chosen trajectory's iLQR controls are executed before replanning."""
    t_max_s: float = 3.0
    """TTC horizon T_max (s); TTC is capped there."""
    max_steps: int | None = None
    """Stop rollouts after this many steps (None: at the clip's end)."""
    terminate_on_collision: bool = True
    """End a rollout at its first collision."""
    stopped_speed_mps: float = 0.5
    """Below this speed the ego counts as stopped (fault attribution)."""
    vehicle: dynamics.VehicleParams = field(default_factory=dynamics.VehicleParams)
    tracker: ilqr.ILQRConfig = field(default_factory=ilqr.ILQRConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)
    obs: ObsConfig = field(default_factory=ObsConfig)
    bev: BEVConfig = field(default_factory=BEVConfig)


@dataclass
class RolloutResult:
    """Per-environment outcome of a finished rollout (all arrays (B,) unless noted).

    ttc: (B, T) per-step TTC (s), NaN after the rollout ended; min_ttc counts a
    collision as 0. progress / expert_progress: metres along the route over the steps
    simulated. rho = ego progress ratio (see ``metrics.progress_ratio``).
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


class BEVWarpEnv:
    """B environments over the clips of ``scene``; env b replays clip ``scene_idx[b]``."""

    def __init__(self, scene: SceneBatch, scene_idx, cfg: EnvConfig = EnvConfig(),
                 provider: BEVProvider | None = None, start_step: int | np.ndarray = 0):
        self.scene = scene
        self.cfg = cfg
        self.provider = provider if provider is not None else RasterProvider(cfg.bev)
        self.idx = np.asarray(scene_idx, dtype=np.int64)
        B = len(self.idx)
        self.B = B
        self.start = np.broadcast_to(np.asarray(start_step, np.int64), (B,)).copy()
        T = scene.num_steps[self.idx]
        self.end = T - 1 if cfg.max_steps is None else np.minimum(T - 1, self.start + cfg.max_steps)
        if np.any(self.start >= self.end):
            raise ValueError("start step must lie before each clip's last step")
        self.t = self.start.copy()
        log = scene.ego_log[self.idx, self.start]
        v0 = scene.ego_speed_log[self.idx, self.start]
        self.state = np.concatenate([log, v0[:, None]], 1)  # (B, 4) x, y, yaw, v
        self.prev_control = np.zeros((B, 2))
        # the logged motion at the start, as pretraining observations see it
        motion = ego_motion_from_log(scene, self.idx, self.start)
        self.accel = motion[:, 1].copy()
        self.yaw_rate = motion[:, 2].copy()
        self.controls = np.zeros((B, cfg.tracker.horizon_steps, 2))
        self.k = np.full(B, cfg.h_reuse, dtype=np.int64)  # index into latched controls
        self.done = np.zeros(B, bool)
        Tm = int(scene.num_steps.max())
        self.ttc = np.full((B, Tm), np.nan)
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

    # -- planning interface -------------------------------------------------------
    def plan_indices(self) -> np.ndarray:
        """Environments that need a new trajectory before the next step."""
        return np.flatnonzero(~self.done & (self.k >= self.cfg.h_reuse))

    def ego_motion(self, idx) -> np.ndarray:
        """(K, 3) speed (m/s), acceleration (m/s²), yaw rate (rad/s)."""
        return np.stack([self.state[idx, 3], self.accel[idx], self.yaw_rate[idx]], -1)

    def reference_bev(self, idx) -> np.ndarray:
        return self.provider.reference(self.scene, self.idx[idx], self.t[idx])

    def warped_bev(self, idx) -> np.ndarray:
        """(K, C, H, W) stored-dtype features warped to the simulated poses."""
        ref = self.reference_bev(idx)
        M = relative_transform(self.state[idx, :3], self.scene.ego_log[self.idx[idx], self.t[idx]])
        border = self.provider.border_for(ref.dtype)
        return warp(ref, M, self.provider.config, border=border)

    def observe(self, idx, bev: np.ndarray | None = None) -> Observation:
        """Observation of environments ``idx`` at their current step."""
        idx = np.asarray(idx, np.int64)
        if bev is None:
            bev = self.warped_bev(idx)
        feats = torch.from_numpy(np.ascontiguousarray(self.provider.decode(bev), dtype=np.float32))
        return build_observation(self.scene, self.idx[idx], self.t[idx], self.state[idx, :3],
                                 self.ego_motion(idx), feats, self.cfg.obs)

    def logged_future(self, idx) -> tuple[np.ndarray, np.ndarray]:
        """(K, Tp, 2) logged ego waypoints in the current simulated ego frame, and mask."""
        idx = np.asarray(idx, np.int64)
        traj, mask = logged_future(self.scene, self.idx[idx], self.t[idx], self.state[idx, :3], self.cfg.plan)
        return traj.numpy().astype(np.float64), mask.numpy()

    def commit(self, idx, traj_ego: np.ndarray) -> None:
        """Latch trajectories (K, Tp, 2) (ego frame at decision time) for environments idx."""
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
        ref = ilqr.reference_from_waypoints(self.state[idx], world, self.cfg.plan.waypoint_dt_s,
                                            self.cfg.vehicle.dt_s, self.cfg.tracker.horizon_steps)
        self.controls[idx] = ilqr.track(self.state[idx], ref, self.cfg.vehicle, self.cfg.tracker,
                                        prev_control=self.prev_control[idx])
        self.k[idx] = 0
        self.decisions[idx] += 1

    # -- stepping --------------------------------------------------------------------
    def advance(self) -> np.ndarray:
        """One 0.1 s step for every running environment; returns the (B,) mask stepped."""
        act = ~self.done
        if np.any(act & (self.k >= self.cfg.h_reuse)):
            raise RuntimeError("some environments need a trajectory (plan_indices) before advancing")
        a = np.flatnonzero(act)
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
        return act

    def _route_s(self, xy: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        idx = np.arange(self.B) if idx is None else idx
        return self.scene.route_projection(self.idx[idx], xy)[0]

    def _events(self, a: np.ndarray | None = None) -> None:
        a = np.arange(self.B) if a is None else a
        if len(a) == 0:
            return
        sc = self.scene
        s, t = self.idx[a], self.t[a]
        ego = self.state[a]
        size = sc.ego_size[s]
        ego_box = np.concatenate([ego[:, :3], size], 1)  # (K, 5)
        ag_pose = sc.agent_pose[s, :, t]  # (K, N, 3)
        ag_box = np.concatenate([ag_pose, sc.agent_size[s]], -1)  # (K, N, 5)
        ag_valid = sc.agent_valid[s, :, t]
        hit = boxes_overlap(ego_box[:, None], ag_box) & ag_valid  # (K, N)
        any_hit = hit.any(1)
        if any_hit.any():
            ag_vel = sc.agent_vel[s, :, t]
            fault = at_fault(ego, ag_box, ag_vel, hit, stopped_speed_mps=self.cfg.stopped_speed_mps).any(1)
            new = any_hit & ~self.collided[a]
            self.collision_step[a[new]] = t[new]
            self.fault[a] |= fault
            self.collided[a] |= any_hit
        # TTC against the logged agents over the next T_max seconds
        dt = sc.dt
        K = int(round(self.cfg.t_max_s / dt)) + 1
        fut = t[:, None] + np.arange(K)[None]  # (K_env, K)
        Tm = sc.agent_pose.shape[2]
        in_clip = fut <= (sc.num_steps[s] - 1)[:, None]
        futc = np.minimum(fut, Tm - 1)
        fpose = sc.agent_pose[s[:, None], :, futc]  # (K_env, K, N, 3)
        fpose = np.swapaxes(fpose, 1, 2)  # (K_env, N, K, 3)
        fsize = np.broadcast_to(sc.agent_size[s][:, :, None, :], fpose.shape[:3] + (2,))
        fbox = np.concatenate([fpose, fsize], -1)
        fvalid = np.swapaxes(sc.agent_valid[s[:, None], :, futc], 1, 2) & in_clip[:, None, :]
        ttc = time_to_collision(ego, self.yaw_rate[a], size, fbox, fvalid, dt_s=dt, t_max_s=self.cfg.t_max_s)
        ttc = np.where(any_hit, 0.0, ttc)
        self.ttc[a, t] = ttc
        on = sc.on_drivable(s, ego[:, :2])
        self.off_road[a] |= ~on
        self.s_now[a] = self._route_s(ego[:, :2], a)
        self.s_ref[a] = self._route_s(sc.ego_log[s, t, :2], a)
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
        min_ttc = np.nanmin(np.where(np.isnan(self.ttc), np.inf, self.ttc), 1)
        min_ttc = np.where(self.collided, 0.0, np.minimum(min_ttc, self.cfg.t_max_s))
        return RolloutResult(
            scene_idx=self.idx.copy(), steps=self.t - self.start, collided=self.collided.copy(),
            at_fault=self.fault.copy(), collision_step=self.collision_step.copy(), off_road=self.off_road.copy(),
            min_ttc=min_ttc, ttc=self.ttc.copy(), progress=self.progress.copy(),
            expert_progress=self.expert_progress.copy(), decisions=self.decisions.copy(),
        )
