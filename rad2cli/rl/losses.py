"""TC-GRPO's clipped objective for the discriminator at its decision points (paper Eq. L, J_RL).

For decision d of rollout i, chosen trajectory τ* with score s_new = D_φ(τ*|o) and the
score s_old it had when it was collected, ratio ρ = s_new / s_old and

    L_d = min(ρ A_i, clip(ρ, 1 − ε, 1 + ε) A_i),
    J = Σ_d w_d (L_d + β H_d) / Σ_d w_d,   w_d = 1 / Σ_i |K_i| of d's group,

so every group counts once and its decisions share its weight (the paper's 1/Σ|K_i|
normalisation). The loss minimised is −J.

With several candidates per decision (ratios, advantages (D, K) and their ``mass``
(D, K), rows summing to 1: ``branch_objective`` "group", :func:`rad2cli.rl.branch.group_masses`)
each decision's term is the mass-weighted sum of its candidates' clipped terms,
L_d = Σ_k m_dk min(ρ_dk A_dk, clip(ρ_dk, 1 − ε, 1 + ε) A_dk).

Plain ``min`` bounds the step only on one side: for A < 0 a ratio that has run above
1 + ε keeps pushing with weight ρ|A|, however far (``neg_overshoot_share`` measures that
share of the gradient). Dual clipping (Ye et al. 2020, ``dual_clip`` = c > 1) bounds the
objective of those decisions below by c·A: ``L_d = max(L_d, c A_i)`` for A < 0, so their
gradient is zero once ρ > c.

``rad2 rl --ratio score`` takes ρ of D's scores as the paper writes it. Measured on the
embedded benchmark, that ratio lets D raise or lower the scores of all M candidates of a
state together: it learns a state value (the behaviour probability of the chosen
candidate stayed at 1/M for 12 batches while the scores spread 0.38–0.90 across states)
and argmax gains nothing. ``--ratio selection`` (default) takes ρ of the selection
probability π(τ*|o) = softmax(s/τ)[τ*] the rollout drew τ* with, the policy that
actually acted, so only a candidate's score relative to its rivals is trained.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from rad2cli.rl.entropy import bernoulli_entropy


class ClippedLoss(NamedTuple):
    loss: torch.Tensor
    """Scalar −J (differentiable): ``pg_loss − β · bonus``."""
    pg_loss: torch.Tensor
    """Scalar −Σ w L / Σ w, the clipped term alone (differentiable)."""
    bonus: torch.Tensor
    """Scalar Σ w H / Σ w, the entropy the bonus rewards (differentiable)."""
    ratio: torch.Tensor
    """(D,) the ratios ρ (detached; of column 0, the chosen candidate, with several)."""
    neg_overshoot_share: float
    """Share of the clipped term's gradient weight (w ρ |A| over the decisions whose term
    has a gradient) from decisions with A < 0 and ρ > 1 + ε."""
    objective: float
    """J without the entropy bonus."""
    ratio_mean: float
    clip_fraction: float
    """Share of decisions whose ratio lies outside [1 − ε, 1 + ε] (of candidates, by mass,
    with several)."""
    approx_kl: float
    """Mean of (ρ − 1) − ln ρ ≥ 0 (the k3 estimator)."""
    entropy: float
    """Weighted mean Bernoulli entropy H̄ of the new scores."""
    pg_rows: torch.Tensor | None = None
    """(D,) each decision's share of ``pg_loss`` (−w L_d / Σ w; they sum to it; differentiable)."""


def clipped_objective(new_scores: torch.Tensor, old_scores: torch.Tensor, advantages: torch.Tensor,
                      weights: torch.Tensor | None = None, clip_eps: float = 0.2, beta: float = 0.0,
                      entropy_scores: torch.Tensor | None = None, dual_clip: float | None = None,
                      mass: torch.Tensor | None = None) -> ClippedLoss:
    """Scores, advantages (D,), or (D, K) with ``mass`` (D, K) (see the module); ``weights``
    (D,); scores in (0, 1]. ``new_scores``/``old_scores`` are whatever the ratio is taken
    of (D's scores, or the selection probabilities of the chosen candidates, see
    :func:`selection_probability`); the entropy bonus is taken of ``entropy_scores`` (D's
    sigmoid scores, any shape with D rows; default ``new_scores``); ``dual_clip``: c > 1
    bounds the term of A < 0 below by c·A (None: off)."""
    w = torch.ones(len(new_scores), dtype=new_scores.dtype) if weights is None else weights.to(new_scores.dtype)
    w = w / w.sum().clamp_min(1e-12)
    ratio = new_scores / old_scores.clamp_min(1e-6)
    adv = advantages.to(new_scores.dtype)
    surr = torch.minimum(ratio * adv, ratio.clamp(1 - clip_eps, 1 + clip_eps) * adv)
    if dual_clip is not None:
        surr = torch.where(adv < 0, torch.maximum(surr, dual_clip * adv), surr)
    ent = bernoulli_entropy(new_scores if entropy_scores is None else entropy_scores)
    if ent.ndim > 1:
        ent = ent.flatten(1).mean(1)
    w_stat = w
    if mass is not None:  # candidates of a decision: their terms summed by mass, the statistics by w·mass
        w_stat = w[:, None] * mass.to(new_scores.dtype)
        rows = -(w_stat * surr).sum(1)
    else:
        rows = -(w * surr)
    obj = -rows.sum()
    bonus = (w * ent).sum()
    loss = -(obj + beta * bonus)
    with torch.no_grad():
        r = ratio.detach()
        clipped = ((r < 1 - clip_eps) | (r > 1 + clip_eps)).to(r.dtype)
        kl = ((r - 1) - r.clamp_min(1e-12).log())
        a = adv.detach()
        live = torch.where(a >= 0, r <= 1 + clip_eps, r >= 1 - clip_eps)  # where the unclipped branch is the min
        if dual_clip is not None:
            live &= (a >= 0) | (r <= dual_clip)
        g = torch.where(live, w_stat * r * a.abs(), torch.zeros_like(r))
        over = ((a < 0) & (r > 1 + clip_eps)).to(r.dtype)
        share = float((g * over).sum() / g.sum()) if float(g.sum()) > 0 else 0.0
    return ClippedLoss(loss, -obj, bonus, r if mass is None else r[:, 0], share, float(obj.detach()),
                       float((w_stat * r).sum()), float((w_stat * clipped).sum()), float((w_stat * kl).sum()),
                       float((w * ent.detach()).sum()), rows)


def selection_probability(scores: torch.Tensor, chosen: torch.Tensor, temperature: float,
                          standardized: bool = False, std_floor: float = 0.0) -> torch.Tensor:
    """π(τ*|o) (D,) of the chosen candidates (``chosen`` (D,); or (D, K) of K candidates
    each, giving (D, K)) under the softmax selection rule
    p_m ∝ exp(s_m / τ) over all M scores (D, M) of a decision — the probability the
    exploring rollout drew τ* with. A ratio of these compares a candidate with its rivals,
    so a score shift shared by all M candidates (a state value) cancels out.
    ``standardized``: the softmax of the scores standardised over the M (``softmax-z``),
    their spread taken as at least ``std_floor`` (``Selector.std_floor``)."""
    if standardized:
        from rad2cli.sim.selection import standardize

        scores = standardize(scores, std_floor=std_floor)
    logp = torch.log_softmax(scores / temperature, 1)
    p = logp.gather(1, chosen.reshape(len(chosen), -1).long()).exp()
    return p if chosen.ndim == 2 else p[:, 0]
