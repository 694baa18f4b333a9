"""One discriminator step: the loss terms, each switched on by one setting, and what they do.

    loss = 1[disc_rl] · L_TC-GRPO − 1[entropy] · β · H̄ + rule_mix · BCE(D, rule labels)

over a minibatch of buffer decisions, all M candidates of each scored (the selection ratio
needs the rivals, the anchor labels all of them). :func:`disc_terms` builds the terms;
:func:`term_grad_norms` measures each one's gradient norm before the shared clip (the
diagnostic that shows which term steers D) and how far the term's direction is shared by
the minibatch's decisions (signal) rather than each one's own (noise); :class:`AgeStats`
gathers the ratio and clip fraction by buffer age (most of a minibatch is 1 to
``buffer_batches − 1`` batches old).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from rad2cli.rl.collect import chosen_plans


class DiscTerms(NamedTuple):
    """The loss of one step and its parts (scalars; tensors differentiable)."""

    loss: torch.Tensor
    """What the step minimises (the terms in force, summed)."""
    pg: object
    """The :class:`~rad2cli.rl.losses.ClippedLoss` of the TC-GRPO term (computed also when
    ``disc_rl`` is off: its diagnostics)."""
    entropy: torch.Tensor
    """−β·H̄, the entropy bonus's term (0 when off)."""
    anchor: torch.Tensor
    """The anchor's BCE, unweighted (0 when ``rule_mix`` is 0)."""
    h_bar: float
    """Mean Bernoulli entropy of the scores the bonus reads."""
    beta: float
    """The bonus's coefficient at this step."""
    score_spread: float = float("nan")
    """Median over the step's decisions of the spread (population std) of D's M scores:
    the σ the softmax-z ratio divides by (``RLConfig.z_std_floor``); NaN when the M
    candidates were not scored."""
    anchor_rows: torch.Tensor | None = None
    """(D,) each decision's anchor BCE over its M candidates (their mean is ``anchor``);
    None when ``rule_mix`` is 0."""


def disc_terms(disc, obs, data: dict, rows: np.ndarray, cfg, lam: float, batch: int,
               prox: np.ndarray | None = None) -> DiscTerms:
    """The loss terms of the step on buffer decisions ``rows`` (observations ``obs``);
    ``lam``: the entropy bonus's λ; ``batch``: the current batch index (buffer ages);
    ``prox`` (``ratio_ref`` "proximal"): (N, K) over the whole buffer, NaN for decisions
    this update has not drawn yet; their probabilities are filled in on first use."""
    from rad2cli.rl.branch import proximal_terms
    from rad2cli.rl.entropy import bernoulli_entropy, entropy_coefficient
    from rad2cli.rl.losses import clipped_objective, selection_probability

    c = cfg
    logit_all = s_all = mass = None
    adv = data["advantage"][rows]
    if c.ratio == "selection" or c.rule_mix > 0:
        logit_all = disc.logits(obs, torch.from_numpy(data["candidates"][rows]))
        s_all = torch.sigmoid(logit_all)
    group = c.credit == "branch" and c.branch_objective == "group"
    if c.ratio == "selection":  # all M candidates: the chosen one's probability among its rivals
        idx = data["branch_idx"][rows] if group else data["chosen"][rows]  # or each branched candidate's
        new = selection_probability(s_all, torch.from_numpy(idx), c.temperature,
                                    standardized=c.explore == "softmax-z", std_floor=c.z_std_floor)
        old, s_ent = (data["branch_old_prob"] if group else data["old_prob"])[rows], s_all
        if group and prox is not None:  # against D at this update's first draw of each decision
            fresh = np.isnan(prox[rows, 0])
            prox[rows[fresh]] = new.detach().double().numpy()[fresh]
            old = prox[rows]
            m, adv = proximal_terms(old, data["branch_adv"][rows], s_all.shape[1])
            mass = torch.from_numpy(m)
        elif group:
            adv, mass = data["branch_adv"][rows], torch.from_numpy(data["branch_mass"][rows])
    else:
        s_ent = new = disc(obs, torch.from_numpy(chosen_plans(data, rows))[:, None])[:, 0]
        old = data["old_score"][rows]
    with torch.no_grad():
        h_bar = float(bernoulli_entropy(s_ent).mean())
        spread = float(s_all.std(1, unbiased=False).median()) if s_all is not None else float("nan")
    beta = entropy_coefficient(lam, h_bar, c.entropy_target) if c.entropy else 0.0
    weight = data["weight"][rows]
    if c.pg_max_age is not None:
        weight = weight * (batch - data["batch"][rows] <= c.pg_max_age)
    out = clipped_objective(new, torch.from_numpy(old).float(), torch.from_numpy(adv).float(),
                            torch.from_numpy(weight).float(), c.clip_eps, beta, entropy_scores=s_ent,
                            dual_clip=c.dual_clip, mass=mass)
    ent = -beta * out.bonus
    if c.disc_rl:
        loss = out.loss  # −(J + β H̄) in one expression: the defaults' steps are those of earlier versions
    else:
        loss = ent if beta > 0 else torch.zeros(())
    anchor, anchor_rows = torch.zeros(()), None
    if c.rule_mix > 0:
        label = torch.from_numpy(data["rule_label"][rows])
        anchor = torch.nn.functional.binary_cross_entropy_with_logits(logit_all, label)
        # per decision for the diagnostic only: the step's own mean stays one reduction (bit for bit as before)
        anchor_rows = torch.nn.functional.binary_cross_entropy_with_logits(logit_all, label, reduction="none").mean(1)
        loss = loss + c.rule_mix * anchor
    return DiscTerms(loss, out, ent, anchor, h_bar, beta, spread, anchor_rows)


def term_grad_norms(terms: DiscTerms, params: list, cfg) -> dict[str, float]:
    """L2 norm of each term's gradient over ``params`` (the graph is kept for the step's own
    backward pass): ``disc/grad_norm/pg`` (the TC-GRPO term, measured also when it is off),
    ``…/entropy`` and ``…/anchor`` (weighted by ``rule_mix``); and
    ``disc/grad_cos_halves/pg`` and ``…/anchor``: the cosine between the term's gradients
    on the minibatch's even-numbered and odd-numbered decisions. Two halves of a sample
    agree (cosine near 1) where the term's expected gradient dominates its per-decision
    noise and are orthogonal (near 0) where noise dominates: with g = ḡ + noise of variance
    σ² per decision, E[cos] ≈ |ḡ|² / (|ḡ|² + 2σ²/D) for D decisions."""
    parts = {"pg": terms.pg.pg_loss, "entropy": terms.entropy}  # the bonus reads 0 while it is inactive
    if cfg.rule_mix > 0:
        parts["anchor"] = cfg.rule_mix * terms.anchor
    out = {}
    for name, t in parts.items():
        if not isinstance(t, torch.Tensor) or not t.requires_grad or (name == "entropy" and terms.beta == 0):
            out[f"disc/grad_norm/{name}"] = 0.0
            continue
        g = torch.autograd.grad(t, params, retain_graph=True, allow_unused=True)
        out[f"disc/grad_norm/{name}"] = float(torch.sqrt(sum((x.detach() ** 2).sum() for x in g if x is not None)))
    for name, per in (("pg", terms.pg.pg_rows), ("anchor", terms.anchor_rows)):
        cos = _halves_cosine(per, params)
        if not np.isnan(cos):  # a term that is off (or a one-decision minibatch) has no halves
            out[f"disc/grad_cos_halves/{name}"] = cos
    return out


def _halves_cosine(per_row, params: list) -> float:
    """Cosine between the gradients of the sums of ``per_row`` (D,) over its even and its
    odd entries (NaN where there are fewer than 2 rows or either gradient is 0)."""
    if per_row is None or not per_row.requires_grad or len(per_row) < 2:
        return float("nan")
    flat = []
    for half in (per_row[0::2].sum(), per_row[1::2].sum()):
        g = torch.autograd.grad(half, params, retain_graph=True, allow_unused=True)
        flat.append(torch.cat([(x if x is not None else torch.zeros_like(p)).detach().flatten().double()
                               for x, p in zip(g, params)]))
    na, nb = flat[0].norm(), flat[1].norm()
    return float(flat[0] @ flat[1] / (na * nb)) if float(na) > 0 and float(nb) > 0 else float("nan")


class AgeStats:
    """Ratio and clip fraction of the TC-GRPO term by buffer age (batches since collection),
    summed over a batch's steps (each decision counted once per step, unweighted)."""

    def __init__(self, capacity: int):
        self.n = np.zeros(capacity)
        self.ratio = np.zeros(capacity)
        self.clipped = np.zeros(capacity)

    def add(self, age: np.ndarray, ratio: torch.Tensor, clip_eps: float) -> None:
        r = ratio.detach().double().numpy()
        age = np.minimum(np.asarray(age, np.int64), len(self.n) - 1)
        np.add.at(self.n, age, 1)
        np.add.at(self.ratio, age, r)
        np.add.at(self.clipped, age, (r < 1 - clip_eps) | (r > 1 + clip_eps))

    def metrics(self) -> dict[str, float]:
        """``disc/age{a}/ratio_mean`` and ``…/clip_fraction`` for each age seen."""
        out = {}
        for a in np.flatnonzero(self.n):
            out[f"disc/age{a}/ratio_mean"] = float(self.ratio[a] / self.n[a])
            out[f"disc/age{a}/clip_fraction"] = float(self.clipped[a] / self.n[a])
        return out
