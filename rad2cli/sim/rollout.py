"""Closed-loop rollouts: a planner drives B environments until their clips end.

The planner proposes M candidates at each decision point; one is chosen (highest score,
or uniformly at random: the imitation baseline of the paper's tables) and latched for
``h_reuse`` steps. A sample of environments is traced for the viewer.
"""

from __future__ import annotations

import numpy as np

from rad2cli.geometry import to_world
from rad2cli.sim.env import BEVWarpEnv, EnvConfig, RolloutResult
from rad2cli.sim.scene import SceneBatch
from rad2cli.sim.trace import RolloutTrace


def _validate_plan(cand: np.ndarray, scores: np.ndarray, K: int, Tp: int, name: str) -> None:
    if cand.ndim != 4 or cand.shape[0] != K or cand.shape[2:] != (Tp, 2):
        raise ValueError(f"planner {name} returned candidates of shape {cand.shape}, expected ({K}, M, {Tp}, 2)")
    if scores.shape != cand.shape[:2]:
        raise ValueError(f"planner {name} returned scores of shape {scores.shape}, expected {cand.shape[:2]}")


def run_closed_loop(
    scene: SceneBatch,
    planner,
    cfg: EnvConfig = EnvConfig(),
    *,
    scene_idx: np.ndarray | None = None,
    select: str = "argmax",
    seed: int = 0,
    trace_envs: np.ndarray | list[int] = (),
    provider=None,
    on_step=None,
    bev_every: int | None = None,
) -> tuple[RolloutResult, list[RolloutTrace]]:
    """Roll ``planner`` out on environments ``scene_idx`` (default: one per clip).

    select: "argmax" (the planner's best) or "random" (uniform over candidates).
    trace_envs: environment indices to record as :class:`RolloutTrace` (with BEVs).
    bev_every: traced BEVs every this many steps (default ``cfg.h_reuse``: what the
    planner saw at its decisions), the rest of a trace at every step.
    """
    if select not in ("argmax", "random"):
        raise ValueError(f"select must be argmax or random, not {select!r}")
    scene_idx = np.arange(scene.num_clips) if scene_idx is None else np.asarray(scene_idx)
    env = BEVWarpEnv(scene, scene_idx, cfg, provider=provider)
    rng = np.random.default_rng(seed)
    Tp = cfg.plan.num_waypoints
    trace_envs = np.asarray(sorted(set(int(i) for i in trace_envs)), np.int64)
    Tm = int(scene.num_steps.max())
    tr: dict[str, np.ndarray] = {}
    if len(trace_envs):
        E = len(trace_envs)
        tr["pose"] = np.full((E, Tm, 3), np.nan)
        tr["cand"] = None
    events: dict[int, list[tuple[int, str]]] = {int(e): [] for e in trace_envs}
    bev_every = max(int(bev_every or cfg.h_reuse), 1)
    bev_steps: list[list[tuple[int, np.ndarray, np.ndarray]]] = [[] for _ in trace_envs]

    def record_step(stepped: np.ndarray):
        """Trace the environments that just moved (stepped: (B,) bool)."""
        if not len(trace_envs):
            return
        live = trace_envs[stepped[trace_envs]]
        for e in live:  # E is small (default 8)
            tr["pose"][np.searchsorted(trace_envs, e), env.t[e]] = env.state[e, :3]
        live = live[(env.t[live] - env.start[live]) % bev_every == 0]
        if len(live):
            to_chw = getattr(env.provider, "to_chw", np.asarray)  # traces are (K, C, H, W)
            ref, warped = to_chw(env.reference_bev(live)), to_chw(env.warped_bev(live))
            rows = np.searchsorted(trace_envs, live)
            for j, r in enumerate(rows):  # compact: only the recorded steps are kept
                bev_steps[r].append((int(env.t[live[j]]), ref[j], warped[j]))

    record_step(np.ones(env.B, bool))
    while not env.done.all():
        idx = env.plan_indices()
        if len(idx):
            obs = env.observe(idx) if planner.needs_observation else None
            cand, scores = planner.plan(obs, env, idx)
            cand, scores = np.asarray(cand, np.float64), np.asarray(scores, np.float64)
            _validate_plan(cand, scores, len(idx), Tp, getattr(planner, "name", "?"))
            if select == "argmax":
                chosen = np.argmax(scores, 1)
            else:
                chosen = rng.integers(0, cand.shape[1], size=len(idx))
            env.commit(idx, cand[np.arange(len(idx)), chosen])
            if len(trace_envs):
                M = cand.shape[1]
                if tr["cand"] is None:
                    tr["cand"] = np.full((len(trace_envs), Tm, M, Tp, 2), np.nan)
                    tr["scores"] = np.full((len(trace_envs), Tm, M), np.nan)
                    tr["chosen"] = np.full((len(trace_envs), Tm), -1, np.int64)
                sel = np.isin(idx, trace_envs)
                for j in np.flatnonzero(sel):
                    e = idx[j]
                    r = np.searchsorted(trace_envs, e)
                    t = env.t[e]
                    tr["cand"][r, t, : cand.shape[1]] = to_world(cand[j], env.state[e, :3])
                    tr["scores"][r, t, : cand.shape[1]] = scores[j]
                    tr["chosen"][r, t] = chosen[j]
        before_coll = env.collided.copy()
        before_off = env.off_road.copy()
        stepped = env.advance()
        for e in trace_envs:
            if env.collided[e] and not before_coll[e]:
                events[int(e)].append((int(env.t[e]), "collision" + (" (at fault)" if env.fault[e] else " (not at fault)")))
            if env.off_road[e] and not before_off[e]:
                events[int(e)].append((int(env.t[e]), "off-road"))
        record_step(stepped)
        if on_step is not None:
            on_step(env)
    res = env.result()
    traces = []
    for r, e in enumerate(trace_envs):
        s = int(env.idx[e])
        clip = scene.clips[s]
        T = int(env.t[e]) + 1
        events[int(e)].append((int(env.t[e]), "end of rollout"))
        prog = env.progress[e]
        traces.append(RolloutTrace(
            clip_id=clip.clip_id, scenario=clip.scenario, dt=scene.dt, rollout=int(e),
            ego_pose=tr["pose"][r, :T], ego_log=scene.ego_log[s, :T], ego_size=scene.ego_size[s],
            agent_pose=scene.agent_pose[s, :, :T], agent_size=scene.agent_size[s],
            agent_valid=scene.agent_valid[s, :, :T],
            agent_kind=np.array([("vehicle", "pedestrian", "cyclist", "static")[k] for k in scene.agent_kind[s]], dtype=object),
            map=clip.map,
            candidates=tr["cand"][r, :T] if tr.get("cand") is not None else np.full((T, 1, Tp, 2), np.nan),
            scores=tr["scores"][r, :T] if tr.get("cand") is not None else np.full((T, 1), np.nan),
            chosen=tr["chosen"][r, :T] if tr.get("cand") is not None else np.full(T, -1),
            ttc=res.ttc[e, :T], progress=_progress_series(env, e, tr["pose"][r, :T], prog),
            bev_ref=np.stack([b[1] for b in bev_steps[r]]) if bev_steps[r] else None,
            bev_warped=np.stack([b[2] for b in bev_steps[r]]) if bev_steps[r] else None,
            bev_config=env.provider.config, events=events[int(e)],
            bev_mask=np.isin(np.arange(T), [b[0] for b in bev_steps[r]]),
        ))
    return res, traces


def _progress_series(env: BEVWarpEnv, e: int, poses: np.ndarray, final: float) -> np.ndarray:
    ok = np.isfinite(poses[:, 0])
    out = np.full(len(poses), np.nan)
    if ok.any():
        s, _ = env.scene.route_projection(np.full(ok.sum(), env.idx[e]), poses[ok, :2])
        out[ok] = s - env.s0[e]
    return out
