"""Counterfactual branches: a decision's advantage from the simulator itself, candidate
against candidate at the same state (``RLConfig.credit`` "branch").

The paper's TC-GRPO gives a decision its rollout's advantage, one scalar spread over the
13–25 decisions of a clip; measured against the rule teacher it says almost nothing
about the choice it credits (docs/rl.md, "Where the signal goes"). A branch asks the
simulator the question the advantage should answer: from the decision's own state
(clip, step, pose, motion), what if the ego had committed to another of the M
candidates? For each branched decision K candidates (the chosen one first, K − 1 others
drawn at random) are each latched and driven for ``branch_steps`` steps in one batched
:class:`~rad2cli.sim.env.BEVWarpEnv` (B = D·K environments, no policy call: each branch
follows its candidate's tracked controls, so the cost is the simulator's alone), with
the logged agents, and scored by the rollout reward over those steps
(:func:`~rad2cli.sim.rewards.rollout_rewards`: r_coll of the branch's TTC, r_eff of its
progress against the expert's over the same steps; mixed by the clip's objective as the
rollouts are). The decision's advantage is its choice's reward against the K's mean, in
units of the spread of its objective's branch rewards over the batch
(:func:`branch_advantages`), so a collision outweighs a pace difference and the
objectives share one scale. Decisions whose K branches score alike carry no signal and
are dropped.

``branch_objective`` "group" trains all K branched candidates instead of the chosen one
alone (:func:`group_masses`, :func:`group_advantages`): the policy gradient's expectation
over the branched set, Σ_k π(a_k) A_k, where "chosen" takes one sample of it. That
estimate does not depend on the policy that drew the choice, so ``ratio_ref``
"proximal" may take its ratio, masses and baseline against D as it is at the update
(:func:`proximal_terms`) instead of the buffered behaviour probabilities.

What a branch does not see: the later decisions (each branch holds its candidate to the
end of the window instead of replanning), and the tracker's warm start and last control
(a branch starts from rest controls, as a rollout does at its first step). It needs
log-replay agents: a reactive agent's state at the decision is not recorded.
"""

from __future__ import annotations

import dataclasses

import numpy as np


def pick_branches(rng: np.random.Generator, chosen: np.ndarray, num_candidates: int, n: int,
                  group: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows (n',), candidates (n', K)): ``n`` of the D decisions (all of them when D ≤ n),
    sorted, and for each the K = ``group`` candidate indices it branches on, its ``chosen``
    (D,) one first and K − 1 others of the M = ``num_candidates`` without repeats."""
    D = len(chosen)
    rows = np.sort(rng.choice(D, size=min(n, D), replace=False)) if D else np.zeros(0, np.int64)
    c = np.asarray(chosen, np.int64)[rows]
    # the others: a random permutation of the M − 1 indices that are not the chosen one
    order = np.argsort(rng.random((len(rows), num_candidates - 1)), axis=1)[:, :group - 1]
    others = order + (order >= c[:, None])
    return rows, np.concatenate([c[:, None], others], 1)


def branch_rewards(scene, env_cfg, scene_idx, step, pose, motion, plans: np.ndarray, is_safety: np.ndarray,
                   cfg) -> tuple[np.ndarray, int]:
    """Rewards (D, K) of branching D decisions (clip ``scene_idx``, ``step``, ``pose``
    (D, 3), ``motion`` (D, 3) speed, acceleration, yaw rate) on the K candidate ``plans``
    (D, K, Tp, 2) (ego frame at the decision), each held for ``cfg.branch_steps``
    simulation steps (fewer where the clip ends or the branch collides) and ranked as the
    rollouts are (:func:`~rad2cli.rl.collect.ranking_rewards`, by the decisions'
    objective ``is_safety`` (D,)); and the env-steps the branches took. ``cfg``: the
    :class:`~rad2cli.rl.config.RLConfig`."""
    from rad2cli.rl.collect import ranking_rewards
    from rad2cli.sim.env import BEVWarpEnv

    plans = np.asarray(plans, np.float64)
    D, K = plans.shape[:2]
    if D == 0:
        return np.zeros((0, K)), 0

    def rep(a):  # (D, …) → (D·K, …), the K branches of a decision side by side
        return np.repeat(np.asarray(a), K, axis=0)

    steps = cfg.branch_steps
    held = dataclasses.replace(env_cfg, h_reuse=steps, max_steps=steps, replan_ttc_s=None, agents="log")
    env = BEVWarpEnv(scene, rep(scene_idx), held, start_step=rep(step), ego_pose=rep(pose), ego_motion=rep(motion))
    env.commit(np.arange(D * K), plans.reshape(D * K, *plans.shape[2:]))
    while not env.done.all():
        env.advance()
    res = env.result()
    return ranking_rewards(res, rep(is_safety), cfg)["total"].reshape(D, K), int(res.steps.sum())


def branch_advantages(rewards: np.ndarray, objective: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """(advantage (D,), informative (D,)) from branch ``rewards`` (D, K), column 0 the
    choice: ``(r_0 − mean_k r_k) / s_o``, with s_o the std of all branch rewards of the
    decision's ``objective`` (D,) in the batch (1 where they are constant); informative:
    the K rewards differ by more than ``tol``."""
    r, scale, informative = _scaled(rewards, objective, tol)
    return np.where(informative, (r[:, 0] - r.mean(1)) / scale, 0.0), informative


def _scaled(rewards, objective, tol):
    """(rewards (D, K) float64, s_o (D,), informative (D,)) of :func:`branch_advantages`."""
    from rad2cli.rl.collect import objective_spread

    r = np.asarray(rewards, np.float64)
    scale = objective_spread(r, np.asarray(objective) == 0)
    return r, np.where(scale > tol, scale, 1.0), (r.max(1) - r.min(1)) > tol


def group_masses(old_prob: np.ndarray, num_candidates: int) -> np.ndarray:
    """Weights (D, K), each row summing to 1, of a decision's K branched candidates in the
    group objective, from their behaviour probabilities ``old_prob`` (D, K) (column 0 the
    chosen one) among M = ``num_candidates``.

    Σ_a π(a) A(a) over all M is estimated by the chosen term exactly and the others from
    the K − 1 drawn uniformly from the M − 1 rest: π(a_0) A_0 + (M − 1)/(K − 1) Σ_{k≥1}
    π(a_k) A_k, unbiased whatever was chosen. The weights are those coefficients times
    π_old (the clipped term's ratio π/π_old brings each back to π), normalised per
    decision (their expectation is Σ_a π_old(a) = 1; normalising trades the estimate's
    exactness for less variance), so every decision carries one unit, as in the chosen
    objective; with K = M they are π_old itself."""
    p = np.asarray(old_prob, np.float64)
    D, K = p.shape
    c = np.full(K, (num_candidates - 1) / max(K - 1, 1))
    c[0] = 1.0
    raw = p * c
    total = raw.sum(1, keepdims=True)
    return np.where(total > 0, raw / np.where(total > 0, total, 1.0), 1.0 / K)


def group_advantages(rewards: np.ndarray, mass: np.ndarray, objective: np.ndarray,
                     tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """(advantages (D, K), informative (D,)): each branched candidate's reward against the
    ``mass``-weighted mean of its decision's K (an estimate of the state's value under
    the behaviour policy), in the same units as :func:`branch_advantages`; rows whose K
    rewards are alike are 0 and not informative."""
    r, scale, informative = _scaled(rewards, objective, tol)
    base = (np.asarray(mass, np.float64) * r).sum(1, keepdims=True)
    return np.where(informative[:, None], (r - base) / scale[:, None], 0.0), informative


def proximal_terms(prox_prob: np.ndarray, adv: np.ndarray, num_candidates: int) -> tuple[np.ndarray, np.ndarray]:
    """(masses (D, K), advantages (D, K)) of the group objective against a proximal policy
    (``ratio_ref`` "proximal"): the masses of :func:`group_masses` from ``prox_prob`` (D, K),
    D's current probabilities of the K branched candidates, and the stored group
    advantages ``adv`` (D, K) re-centred on them. Re-centring is exact: with advantages
    (r − Σ m r)/s under any masses m, subtracting their mean under m' gives (r − Σ m' r)/s,
    the candidates' rewards against the state's value under the proximal policy."""
    mass = group_masses(prox_prob, num_candidates)
    a = np.asarray(adv, np.float64)
    return mass, a - (mass * a).sum(1, keepdims=True)
