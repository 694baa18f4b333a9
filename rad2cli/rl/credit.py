"""Credit per latched interval: a decision's advantage from what its own interval (or
the rest of its rollout) did, against the group's other rollouts at the same time.

The paper's TC-GRPO gives every decision of rollout i the rollout's advantage A_i, so
one scalar lands on all 13–25 decisions of a clip, the ones after the worst moment
included. With ``RLConfig.credit``:

- ``"interval"``: the safety reward of a decision at step t is the r_coll margin of its
  own latched interval, ``R_i(t) = min_{t < s ≤ t + H_reuse} T_{i,s} − T_max`` (the
  states its controls drive to; the TTC at t is the previous decision's doing);
- ``"to_go"``: the bottleneck from the decision on, ``R_i(t) = min_{s > t} T_{i,s} −
  T_max``; the first decision's equals the paper's r_coll.

Every rollout of a group has a value at every step, so the baseline is the group's at
the same step: ``A_{i,t} = (R_i(t) − mean_g R(t)) / std_g R(t)`` (0 where the group's
rollouts agree). Only the safety term changes: a decision's reward is its rollout's
ranking reward with r_coll replaced by R_i(t) where r_coll counts (safety clips under
``reward_mix`` "objective", every clip under "sum"); efficiency decisions keep their
rollout's r_eff, which is only measured at the end, so their advantage is A_i.
"""

from __future__ import annotations

import numpy as np


def interval_margins(margin: np.ndarray, h_reuse: int) -> np.ndarray:
    """(B, T) ``min_{t < s ≤ t + h} margin[:, s]`` for every step t of (B, T) capped TTC
    ``margin`` (steps past the end read as the last step, as ``interval_min_ttc``)."""
    T = margin.shape[1]
    idx = np.minimum(np.arange(T)[:, None] + 1 + np.arange(h_reuse)[None], T - 1)
    return margin[:, idx].min(-1)


def to_go_margins(margin: np.ndarray, t_max_s: float) -> np.ndarray:
    """(B, T) ``min_{s > t} margin[:, s]`` for every step t (T_max after the last step)."""
    suffix = np.minimum.accumulate(margin[:, ::-1], axis=1)[:, ::-1]
    return np.concatenate([suffix[:, 1:], np.full((len(margin), 1), t_max_s)], axis=1)


def step_rewards(credit: str, margin: np.ndarray, t_max_s: float, h_reuse: int, total: np.ndarray,
                 r_coll: np.ndarray, coll_weight: np.ndarray) -> np.ndarray:
    """(B, T) the reward a decision at step t of rollout b is ranked by: ``total`` (B,)
    with its r_coll share (``coll_weight`` (B,) × ``r_coll`` (B,)) replaced by that of the
    decision's interval (``credit`` "interval") or of the rest of the rollout ("to_go")."""
    if credit == "interval":
        local = interval_margins(margin, h_reuse) - t_max_s
    elif credit == "to_go":
        local = to_go_margins(margin, t_max_s) - t_max_s
    else:
        raise ValueError(f"credit must be interval or to_go, not {credit!r}")
    w = np.asarray(coll_weight, np.float64)[:, None]
    return np.asarray(total, np.float64)[:, None] + w * (local - np.asarray(r_coll, np.float64)[:, None])


def step_advantages(rewards: np.ndarray, group: np.ndarray, env: np.ndarray, step: np.ndarray) -> np.ndarray:
    """(D,) advantages of decisions (``env``, ``step``) (D,) from step rewards (B, T),
    standardised over the rollouts of each environment's ``group`` (B,) at that step:
    :func:`~rad2cli.rl.advantages.group_advantages` with one group per (group, step)."""
    from rad2cli.rl.advantages import group_advantages

    B, T = rewards.shape
    _, g = np.unique(np.asarray(group), return_inverse=True)
    cells = (g[:, None] * T + np.arange(T)[None]).ravel()
    return group_advantages(rewards.ravel(), cells).advantages.reshape(B, T)[env, step]


def chosen_label_z(labels: np.ndarray, chosen: np.ndarray | None, standardise: bool = True) -> np.ndarray:
    """(D,) the z-score of each decision's chosen candidate (``chosen`` (D,)) among its M
    candidates' rule labels (D, M): (label − mean) / std over the M; 0 where they agree.
    ``chosen`` None: the teacher's own pick (the best label), the most a choice can score.
    ``standardise`` False: the gap label − mean in label units, so a candidate that hits
    (label 0) weighs more than pace differences of hundredths (most decisions have no
    hitting candidate, and there the z-score blows those up to full scale)."""
    lab = np.asarray(labels, np.float64)
    if not len(lab):
        return np.zeros(0)
    sd = lab.std(1)
    pick = lab.max(1) if chosen is None else lab[np.arange(len(lab)), np.asarray(chosen, np.int64)]
    if not standardise:
        return pick - lab.mean(1)
    return np.where(sd > 1e-12, (pick - lab.mean(1)) / np.maximum(sd, 1e-12), 0.0)


def label_signal_metrics(advantage: np.ndarray, label_z: np.ndarray, objective: np.ndarray,
                         best_z: np.ndarray | None = None) -> dict[str, float]:
    """``adv/label_corr`` (and ``…/safety``, ``…/efficiency``): Pearson's correlation over
    decisions between their ``advantage`` (D,) and the rule teacher's verdict on their
    choice ``label_z`` (D,) (:func:`chosen_label_z`), by ``objective`` (D,) 0 safety / 1
    efficiency (left out where either side is constant); ``adv/chosen_label_z``: the
    verdict's mean, how much better than a random candidate the behaviour policy chooses,
    and ``adv/best_label_z`` the mean of ``best_z`` (D,), the teacher's own picks."""
    a, z, obj = np.asarray(advantage, np.float64), np.asarray(label_z, np.float64), np.asarray(objective)
    out = {"adv/chosen_label_z": float(z.mean())} if len(z) else {}
    if best_z is not None and len(best_z):
        out["adv/best_label_z"] = float(np.mean(best_z))
    for key, part in (("adv/label_corr", np.ones(len(a), bool)), ("adv/label_corr/safety", obj == 0),
                      ("adv/label_corr/efficiency", obj == 1)):
        if part.sum() >= 2 and a[part].std() > 0 and z[part].std() > 0:
            out[key] = float(np.corrcoef(a[part], z[part])[0, 1])
    return out


def oracle_advantages(credit: str, labels: np.ndarray, chosen: np.ndarray) -> np.ndarray:
    """(D,) the advantages of ``credit`` "oracle" (the verdict's z-score) or "oracle_gap"
    (label units) from the decisions' rule labels (D, M) and choices (D,)."""
    if credit not in ("oracle", "oracle_gap"):
        raise ValueError(f"credit must be oracle or oracle_gap, not {credit!r}")
    return chosen_label_z(labels, chosen, standardise=credit == "oracle")
