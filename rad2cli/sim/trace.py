"""What a simulated rollout leaves behind for inspection (one environment, T steps).

Produced by the environment's recorder for a sample of environments, consumed by the
Rerun logger (``rad2cli.viz``). Plain numpy so the viewer never imports the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rad2cli.data.clip import MapElement
from rad2cli.sim.types import BEVConfig


@dataclass
class RolloutTrace:
    """One rollout. T simulated steps, N agents, M candidates of Tp waypoints.

    ego_pose:    (T, 3) simulated ego pose (world x, y, yaw)
    ego_log:     (T, 3) logged ego pose
    ego_size:    (2,) length, width (m)
    agent_pose:  (N, T, 3); agent_size (N, 2); agent_valid (N, T); agent_kind (N,) str
    candidates:  (T, M, Tp, 2) world-frame candidates, NaN at steps with no decision
    scores:      (T, M) planner scores, NaN at steps with no decision
    chosen:      (T,) index of the chosen candidate, -1 at latched (no-decision) steps
    ttc:         (T,) time-to-collision (s, capped at T_max)
    progress:    (T,) progress along the route since the start (m)
    bev_ref:     (T, C, H, W) reference features, or (S, C, H, W) for the S steps of
                 ``bev_mask``, or None
    bev_warped:  warped features the planner saw, shaped like ``bev_ref``, or None
    bev_mask:    (T,) bool, steps whose BEVs were recorded (None: all)
    events:      (step, text) pairs: collisions, off-road, end of rollout
    """

    clip_id: str
    scenario: str
    dt: float
    rollout: int
    ego_pose: np.ndarray
    ego_log: np.ndarray
    ego_size: np.ndarray
    agent_pose: np.ndarray
    agent_size: np.ndarray
    agent_valid: np.ndarray
    agent_kind: np.ndarray
    map: tuple[MapElement, ...]
    candidates: np.ndarray
    scores: np.ndarray
    chosen: np.ndarray
    ttc: np.ndarray
    progress: np.ndarray
    bev_ref: np.ndarray | None = None
    bev_warped: np.ndarray | None = None
    bev_config: BEVConfig = field(default_factory=BEVConfig)
    events: list[tuple[int, str]] = field(default_factory=list)
    bev_mask: np.ndarray | None = None
    planner: str = ""
    """Name of the planner that drove the rollout ("" when unnamed)."""
    signals: tuple = ()
    """The clip's traffic signals (:class:`rad2cli.data.clip.TrafficSignal`; their states cover
    the clip's steps, of which the trace shows the first T)."""


class TraceRecorder:
    """Rollout observer that records :class:`RolloutTrace` s of a few environments.

    Poses every step, candidates/scores/chosen at decisions (world frame), BEVs (reference
    and warped) every ``bev_every`` steps; events and TTC/progress series come from the
    rollout record at the end. ``traces`` holds the result.
    """

    def __init__(self, envs, bev_every: int, planner: str = ""):
        self.planner = planner
        self.envs = np.asarray(sorted(set(int(i) for i in envs)), np.int64)
        self.bev_every = max(int(bev_every), 1)
        self.traces: list[RolloutTrace] = []

    def _row(self, e: int) -> int:
        return int(np.searchsorted(self.envs, e))

    def on_reset(self, env) -> None:
        E, Tm = len(self.envs), int(env.scene.num_steps.max())
        self.pose = np.full((E, Tm, 3), np.nan)
        self.cand = self.scores = self.chosen = None
        self.bev: list[list[tuple[int, np.ndarray, np.ndarray]]] = [[] for _ in self.envs]
        self._record(env, np.ones(env.B, bool))

    def on_decision(self, env, idx, cand, scores, chosen) -> None:
        from rad2cli.geometry import to_world

        sel = np.flatnonzero(np.isin(idx, self.envs))
        if not len(sel):
            return
        E, Tm = len(self.envs), self.pose.shape[1]
        M, Tp = cand.shape[1], cand.shape[2]
        if self.cand is None:
            self.cand = np.full((E, Tm, M, Tp, 2), np.nan)
            self.scores = np.full((E, Tm, M), np.nan)
            self.chosen = np.full((E, Tm), -1, np.int64)
        for j in sel:  # E is small (default 8)
            e = idx[j]
            r, t = self._row(e), env.t[e]
            self.cand[r, t, :M] = to_world(cand[j], env.state[e, :3])
            self.scores[r, t, :M] = scores[j]
            self.chosen[r, t] = chosen[j]

    def on_step(self, env, stepped) -> None:
        self._record(env, stepped)

    def _record(self, env, stepped) -> None:
        live = self.envs[stepped[self.envs]]
        for e in live:
            self.pose[self._row(e), env.t[e]] = env.state[e, :3]
        live = live[(env.t[live] - env.start[live]) % self.bev_every == 0]
        if len(live):
            to_chw = getattr(env.provider, "to_chw", np.asarray)  # traces are channel-first (C, H, W)
            ref, warped = to_chw(env.reference_bev(live)), to_chw(env.warped_bev(live))
            for j, e in enumerate(live):  # compact: only the recorded steps are kept
                self.bev[self._row(e)].append((int(env.t[e]), ref[j], warped[j]))

    def on_end(self, env, res) -> None:
        sc = env.scene
        kinds = np.array(("vehicle", "pedestrian", "cyclist", "static"), dtype=object)
        tracks, rows = env.agents.tracks()
        for r, e in enumerate(self.envs):
            s = int(env.scene_idx[e])
            clip = sc.clips[s]
            T = int(env.t[e]) + 1
            events = []
            if res.collision_step[e] >= 0:
                events.append((int(res.collision_step[e]),
                               "collision" + (" (at fault)" if res.at_fault[e] else " (not at fault)")))
            off = np.flatnonzero(res.step_off_road[e, :T])
            if len(off):
                events.append((int(off[0]), "off-road"))
            events.sort()
            events.append((int(env.t[e]), "end of rollout"))
            Tp = env.cfg.plan.num_waypoints
            have = self.cand is not None
            steps = [b[0] for b in self.bev[r]]
            self.traces.append(RolloutTrace(
                clip_id=clip.clip_id, scenario=clip.scenario, dt=sc.dt, rollout=int(e),
                ego_pose=self.pose[r, :T], ego_log=sc.ego_log[s, :T], ego_size=sc.ego_size[s],
                agent_pose=tracks.pose[rows[e], :, :T], planner=self.planner,
                agent_size=sc.agent_size[s], agent_valid=sc.agent_valid[s, :, :T],
                agent_kind=kinds[sc.agent_kind[s]], map=clip.map, signals=clip.signals,
                candidates=self.cand[r, :T] if have else np.full((T, 1, Tp, 2), np.nan),
                scores=self.scores[r, :T] if have else np.full((T, 1), np.nan),
                chosen=self.chosen[r, :T] if have else np.full(T, -1),
                ttc=res.ttc[e, :T], progress=res.step_progress[e, :T],
                bev_ref=np.stack([b[1] for b in self.bev[r]]) if steps else None,
                bev_warped=np.stack([b[2] for b in self.bev[r]]) if steps else None,
                bev_config=env.provider.config, events=events, bev_mask=np.isin(np.arange(T), steps),
            ))
