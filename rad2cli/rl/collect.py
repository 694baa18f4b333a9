"""One RL batch's collection, as pure steps the recipe calls top to bottom:

1. :func:`draw_groups` — C clips from the train subsets, balanced between the objectives,
   G rollouts each (the advantage groups);
2. (the rollouts themselves: :func:`rad2cli.rl.rollouts.collect_batch`);
3. :func:`score_groups` — rewards per rollout, group advantages, clip filtering;
   :func:`decision_advantages` — each decision's advantage (its rollout's, or with
   ``credit`` its latched interval's: :mod:`rad2cli.rl.credit`);
4. :func:`decision_batch` — the kept decisions as the buffer stores them (keys, not
   observations) with their advantage, group weight, latched-interval front TTC (OGO's
   trigger) and age;
5. :func:`collect_metrics` — the batch's ``rollout/`` and ``adv/`` metrics.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Groups(NamedTuple):
    """The environments of one batch: C clips × G rollouts, B = C·G."""

    rows: np.ndarray
    """(C,) the clips drawn, rows of the train scene."""
    scene_idx: np.ndarray
    """(B,) each environment's clip (the rows repeated G times)."""
    rollout_idx: np.ndarray
    """(B,) each environment's rollout number (seeds its random stream; new every batch)."""
    group: np.ndarray
    """(B,) each environment's group, 0..C−1."""


def draw_groups(rng: np.random.Generator, objective: np.ndarray, clips_per_batch: int, group_size: int,
                batch: int) -> Groups:
    """C = ``clips_per_batch`` clips drawn from the train rows of each objective in turn
    (``objective`` (N,) 0 safety / 1 efficiency; the first objectives get the remainder),
    with replacement only where an objective has fewer clips than its share."""
    pools = [p for p in (np.flatnonzero(objective == o) for o in (0, 1)) if len(p)]
    picks = []
    for i, p in enumerate(pools):
        k = clips_per_batch // len(pools) + (1 if i < clips_per_batch % len(pools) else 0)
        picks.append(rng.choice(p, size=k, replace=len(p) < k))
    rows = np.concatenate(picks)
    G = group_size
    return Groups(rows, np.repeat(rows, G), np.tile(np.arange(G), len(rows)) + batch * G,
                  np.repeat(np.arange(len(rows)), G))


def score_groups(res, groups: Groups, is_safety: np.ndarray, cfg):
    """(rewards dict, :class:`~rad2cli.rl.advantages.GroupAdvantages`, kept environments
    (B,)) of a batch's rollout record; ``is_safety`` (B,) by each environment's clip."""
    from rad2cli.rl.advantages import group_advantages

    rw = ranking_rewards(res, is_safety, cfg)
    ga = group_advantages(rw["total"], groups.group, filter_thresholds(rw["total"], is_safety, cfg))
    keep = ga.keep if cfg.filter else np.ones(len(groups.group), bool)
    return rw, ga, keep


def ranking_rewards(res, is_safety: np.ndarray, cfg) -> dict[str, np.ndarray]:
    """:func:`~rad2cli.sim.rewards.rollout_rewards` of a rollout record (B environments)
    with ``total`` (B,) the reward they are ranked by: mixed by ``is_safety`` (B,) per
    ``cfg.reward_mix``, the road counted per ``cfg.off_road`` (rollouts and branches alike)."""
    from rad2cli.sim.rewards import RewardConfig, mix_by_objective, rollout_rewards

    fails = cfg.off_road == "fail"
    rw = rollout_rewards(res, RewardConfig(off_road_fails=fails))
    failed = res.collided | res.off_road if fails else res.collided
    rw["total"] = mix_by_objective(rw, is_safety, cfg.reward_mix, failed, cfg.eff_collision_penalty)
    return rw


def filter_thresholds(rewards: np.ndarray, is_safety: np.ndarray, cfg) -> float | np.ndarray:
    """Clip filtering's reward-std threshold: 0 without filtering, ``filter_std``, or with
    ``filter_rel`` per rollout (B,) that × the std of its objective's rewards in the batch."""
    if not cfg.filter:
        return 0.0
    if cfg.filter_rel is None:
        return cfg.filter_std
    return cfg.filter_rel * objective_spread(rewards, is_safety)


def objective_spread(rewards: np.ndarray, is_safety: np.ndarray) -> np.ndarray:
    """(N,) for each row of ``rewards`` (N, …) the std of all rewards of the rows of its
    objective (``is_safety`` (N,)) in the batch: the reward scale of filtering and of the
    branch advantages (:func:`rad2cli.rl.branch.branch_advantages`)."""
    is_safety = np.asarray(is_safety, bool)
    scale = np.zeros(len(rewards))
    for part in (is_safety, ~is_safety):
        if part.any():
            scale[part] = np.std(rewards[part])
    return scale


def interval_min_ttc(ttc: np.ndarray, t_max_s: float, env: np.ndarray, step: np.ndarray, h_reuse: int) -> np.ndarray:
    """(D,) min TTC over the states each decision's latched controls drive to, steps
    step + 1 .. step + h_reuse of its environment's (B, T) TTC record (the TTC at ``step``
    itself is the previous decision's doing; NaN: not simulated, read as T_max)."""
    from rad2cli.rl.credit import interval_margins

    return interval_margins(np.nan_to_num(ttc, nan=t_max_s), h_reuse)[env, step]


def decision_advantages(res, rw: dict, ga, groups: Groups, is_safety: np.ndarray, cfg) -> np.ndarray:
    """(D,) the advantage of each decision of ``res.decision_log``: its rollout's
    (``cfg.credit`` "rollout"), or from its latched interval ("interval") or the rest of
    its rollout ("to_go"), against the group at the same step (:mod:`rad2cli.rl.credit`);
    "oracle", "oracle_gap": its rollout's here (the recipe replaces it with the teacher's
    verdict on the kept decisions, after it has read how the two agree); "branch": its
    rollout's here too (the recipe replaces it with the branches', :mod:`rad2cli.rl.branch`)."""
    log = res.decision_log
    if cfg.credit in ("rollout", "branch", "oracle", "oracle_gap"):
        return ga.advantages[log.env]
    from rad2cli.rl.credit import step_advantages, step_rewards
    from rad2cli.sim.rewards import RewardConfig, step_margins

    w = np.full(len(groups.group), RewardConfig().w_coll) if cfg.reward_mix == "sum" else np.asarray(is_safety, float)
    margins = step_margins(res, cfg.off_road == "fail")
    r = step_rewards(cfg.credit, margins, res.t_max_s, cfg.h_reuse, rw["total"], rw["r_coll"], w)
    return step_advantages(r, groups.group, log.env, log.step)


def decision_batch(res, advantage: np.ndarray, keep_env: np.ndarray, groups: Groups, objective: np.ndarray,
                   batch: int, h_reuse: int) -> dict[str, np.ndarray]:
    """The decisions of the kept groups, as the buffer stores them: keys (scene_idx, step,
    pose, motion, candidates, chosen), what the behaviour policy did (old_score, old_prob),
    the decision's ``advantage`` (D,), the group weight 1 / (the group's decisions), the objective,
    the latched interval's min TTC, the batch index and, with reactive agents, the agent
    inputs each decision observed."""
    log = res.decision_log
    env = log.env
    C = len(groups.rows)
    n_dec_group = np.bincount(groups.group[env], minlength=C)
    out = {
        "scene_idx": log.scene_idx, "step": log.step, "pose": log.pose, "motion": log.motion,
        "old_score": log.chosen_score.astype(np.float64),
        "candidates": log.candidates.astype(np.float32), "chosen": log.chosen.astype(np.int64),
        "old_prob": log.prob.astype(np.float64),
        "advantage": np.asarray(advantage, np.float64), "weight": 1.0 / np.maximum(n_dec_group[groups.group[env]], 1),
        "objective": objective[log.scene_idx].astype(np.int64),
        "min_ttc": interval_min_ttc(res.ttc if res.ttc_front is None else res.ttc_front, res.t_max_s, env, log.step,
                                    h_reuse),
        "batch": np.full(len(log), batch),
    }
    if log.agent_feats is not None:
        out.update(agent_feats=log.agent_feats, agent_kind=log.agent_kind, agent_mask=log.agent_mask)
    keep = keep_env[env]
    return {k: v[keep] for k, v in out.items()}


def chosen_plans(data: dict, rows: np.ndarray) -> np.ndarray:
    """The executed trajectories (len(rows), Tp, 2) of buffer decisions ``rows``."""
    return data["candidates"][rows, data["chosen"][rows]]


def collect_metrics(res, rw: dict, ga, keep_env: np.ndarray, groups: Groups, objective: np.ndarray,
                    seconds: float, kept_advantage: np.ndarray | None = None) -> dict[str, float]:
    """The batch's ``rollout/``, ``adv/`` and ``time/collect_s`` metrics; with
    ``kept_advantage`` (the buffered decisions' advantages) also their mean |A| and the
    share of them at 0 (``adv/decision_*``)."""
    log = res.decision_log
    kept = ga.advantages[keep_env]
    m = {"rollout/reward_mean": float(rw["total"].mean()), "rollout/reward_std_in_group": float(ga.group_std.mean()),
         "rollout/collision_rate": float(res.collided.mean()), "rollout/rho_mean": float(rw["rho"].mean()),
         "rollout/filtered_share": float(1 - keep_env.mean()), "rollout/decisions": float(len(log)),
         "rollout/env_steps": float(res.steps.sum()),
         "rollout/env_steps_per_s": int(res.steps.sum()) / max(seconds, 1e-9),
         "adv/mean": float(kept.mean() if len(kept) else 0.0),
         "adv/abs_mean": float(np.abs(kept).mean() if len(kept) else 0.0),
         "time/collect_s": seconds, "rollout/behaviour_prob_mean": float(log.prob.mean())}
    if kept_advantage is not None and len(kept_advantage):
        m["adv/decision_abs_mean"] = float(np.abs(kept_advantage).mean())
        m["adv/decision_zero_share"] = float((kept_advantage == 0).mean())
    obj = objective[groups.rows[groups.group]]
    for o, name in ((0, "safety"), (1, "efficiency")):
        if (obj == o).any():
            m[f"rollout/{name}/reward_mean"] = float(rw["total"][obj == o].mean())
            m[f"rollout/{name}/reward_std"] = float(rw["total"][obj == o].std())
    return m
