"""The discriminator step's pieces: dual clipping and the overshoot share (hand-computed),
the per-term gradient norms, the by-age statistics, the bounded entropy coefficient."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rad2cli.rl.disc_update import AgeStats, DiscTerms, term_grad_norms
from rad2cli.rl.entropy import lambda_step
from rad2cli.rl.losses import clipped_objective


def test_dual_clip_bounds_negative_advantage_terms_below_by_c_times_a():
    new = torch.tensor([0.9, 0.5, 0.1, 0.5], requires_grad=True)
    old = torch.tensor([0.5, 0.5, 0.5, 0.5])  # ratios 1.8, 1.0, 0.2, 1.0
    adv = torch.tensor([-1.0, -1.0, -1.0, 2.0])
    plain = clipped_objective(new, old, adv, clip_eps=0.2)
    dual = clipped_objective(new, old, adv, clip_eps=0.2, dual_clip=1.5)
    # plain: min(1.8·−1, 1.2·−1) = −1.8; −1; min(0.2·−1, 0.8·−1) = −0.8; min(2, 2) = 2 → mean −0.4
    assert plain.objective == pytest.approx((-1.8 - 1.0 - 0.8 + 2.0) / 4)
    # dual: max(−1.8, 1.5·−1) = −1.5 for the overshooting sample; the others unchanged
    assert dual.objective == pytest.approx((-1.5 - 1.0 - 0.8 + 2.0) / 4)
    dual.loss.backward()
    assert new.grad[0] == 0.0 and new.grad[1] != 0.0  # bounded: no push once ρ > c
    # gradient weights w ρ |A| where the unclipped branch is live: 1.8, 1.0, (0.2 clipped: 0), 2.0
    assert plain.neg_overshoot_share == pytest.approx(1.8 / (1.8 + 1.0 + 2.0))
    assert dual.neg_overshoot_share == 0.0
    torch.testing.assert_close(plain.ratio, torch.tensor([1.8, 1.0, 0.2, 1.0]))


def test_the_loss_parts_add_up_to_the_loss():
    new = torch.tensor([0.6, 0.3])
    out = clipped_objective(new, torch.tensor([0.5, 0.5]), torch.tensor([1.0, -1.0]), beta=0.7)
    torch.testing.assert_close(out.loss, out.pg_loss - 0.7 * out.bonus)
    h = -(new * new.log() + (1 - new) * (1 - new).log())
    torch.testing.assert_close(out.bonus, h.mean())


def test_term_gradient_norms_are_each_terms_own():
    w = torch.nn.Parameter(torch.tensor([3.0, 4.0]))
    pg = type("PG", (), {"pg_loss": (w * torch.tensor([1.0, 0.0])).sum(), "pg_rows": None})()  # gradient (1, 0)
    anchor = (w ** 2).sum() / 2  # gradient w = (3, 4), norm 5
    ent = -0.1 * w.sum()  # gradient (−0.1, −0.1)
    terms = DiscTerms(pg.pg_loss + ent + 2.0 * anchor, pg, ent, anchor, 0.5, 0.1)
    cfg = type("C", (), {"rule_mix": 2.0})()
    got = term_grad_norms(terms, [w], cfg)
    assert got["disc/grad_norm/pg"] == pytest.approx(1.0)
    assert got["disc/grad_norm/anchor"] == pytest.approx(10.0)  # weighted by rule_mix
    assert got["disc/grad_norm/entropy"] == pytest.approx(math.hypot(0.1, 0.1))
    off = term_grad_norms(DiscTerms(anchor, pg, torch.zeros(()), anchor, 0.5, 0.0), [w], cfg)
    assert off["disc/grad_norm/entropy"] == 0.0 and set(off) == set(got)  # the same keys every step
    terms.loss.backward()  # the graph is still there for the step itself
    torch.testing.assert_close(w.grad, torch.tensor([1.0 - 0.1 + 6.0, -0.1 + 8.0]))


def test_the_halves_cosine_compares_the_even_and_odd_decisions_gradients():
    """PG rows with gradients (1, 0), (0, 1), (1, 0), (1, 1): the even half sums to (2, 0),
    the odd to (1, 2), cosine 2 / (2·√5); anchor rows with gradients (1, 1) and (2, 2)
    point the same way: 1. The per-row parts of a real step add up to its terms."""
    w = torch.nn.Parameter(torch.tensor([3.0, 4.0]))
    rows = torch.stack([w @ torch.tensor(v) for v in ([1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0])])
    pg = type("PG", (), {"pg_loss": rows.sum(), "pg_rows": rows})()
    anchor_rows = torch.stack([w @ torch.tensor([1.0, 1.0]), w @ torch.tensor([2.0, 2.0])])
    terms = DiscTerms(rows.sum(), pg, torch.zeros(()), anchor_rows.mean(), 0.5, 0.0, anchor_rows=anchor_rows)
    got = term_grad_norms(terms, [w], type("C", (), {"rule_mix": 1.0})())
    assert got["disc/grad_cos_halves/pg"] == pytest.approx(1 / math.sqrt(5))
    assert got["disc/grad_cos_halves/anchor"] == pytest.approx(1.0)
    out = clipped_objective(torch.tensor([0.6, 0.3, 0.5]), torch.tensor([0.5, 0.5, 0.5]),
                            torch.tensor([1.0, -1.0, 2.0]), torch.tensor([1.0, 1.0, 2.0]))
    torch.testing.assert_close(out.pg_rows.sum(), out.pg_loss)
    # −w L / Σw: L = (1.2, min(0.6·−1, 0.8·−1), 1.0·2) = (1.2, −0.8, 2.0), w / Σw = (¼, ¼, ½)
    torch.testing.assert_close(out.pg_rows, torch.tensor([-0.3, 0.2, -1.0]))


def test_age_stats_split_ratio_and_clip_fraction_by_buffer_age():
    st = AgeStats(4)
    st.add(np.array([0, 0, 2, 9]), torch.tensor([1.0, 1.5, 0.7, 1.1]), 0.2)
    m = st.metrics()
    assert m["disc/age0/ratio_mean"] == pytest.approx(1.25) and m["disc/age0/clip_fraction"] == 0.5
    assert m["disc/age2/clip_fraction"] == 1.0
    assert m["disc/age3/ratio_mean"] == pytest.approx(1.1)  # older than the capacity: the oldest bin
    assert "disc/age1/ratio_mean" not in m


def test_lambda_stops_rising_at_the_bound():
    lam = -2.0
    for _ in range(200):
        lam = lambda_step(lam, 0.1, 0.45, 0.5, math.log(0.5))
    assert lam == pytest.approx(math.log(0.5))
    assert lambda_step(-2.0, 0.5, 0.45, 0.5, math.log(0.5)) == -2.0  # above target: unchanged


class _LinearDisc(torch.nn.Module):
    """Logits linear in a candidate's three features: D's interface, hand-checkable."""

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.tensor([0.8, -0.5, 0.3]))

    def logits(self, obs, candidates):
        return candidates @ self.w


def _group_buffer(rng, n=6, m=4):
    """A group-objective buffer of n decisions, every one of the m candidates branched
    (K = M), with stale behaviour probabilities and the advantages stored under them."""
    from rad2cli.rl.branch import group_advantages, group_masses

    idx = np.stack([rng.permutation(m) for _ in range(n)])
    stale = rng.dirichlet(np.ones(m), n)
    mass = group_masses(stale, m)
    adv, _ = group_advantages(rng.normal(size=(n, m)), mass, np.array([0, 1] * (n // 2)))
    return {"candidates": rng.normal(size=(n, m, 3)).astype(np.float32), "branch_idx": idx, "chosen": idx[:, 0],
            "branch_old_prob": stale, "old_prob": stale[:, 0], "branch_mass": mass, "branch_adv": adv,
            "advantage": adv[:, 0], "weight": np.ones(n), "batch": np.zeros(n, np.int64)}


def test_proximal_ratio_gives_the_exact_policy_gradient_at_d_whatever_the_behaviour_policy():
    """``ratio_ref=proximal`` with K = M: on a decision's first draw in an update its ratio
    is 1 and the step's gradient is that of −mean_d Σ_k π_dk A_dk, D's own expected
    advantage, however stale the stored behaviour probabilities; a decision drawn again in
    the same update keeps the probability of its first draw."""
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.disc_update import disc_terms
    from rad2cli.rl.losses import selection_probability

    cfg = RLConfig(credit="branch", branch_objective="group", ratio_ref="proximal", rule_mix=0.0, entropy=False,
                   candidates=4, branch_group=4, group_size=2)
    data = _group_buffer(np.random.default_rng(0))
    disc = _LinearDisc()
    prox = np.full(data["branch_idx"].shape, np.nan)
    first = np.array([0, 1, 2])
    t = disc_terms(disc, None, data, first, cfg, 0.0, 0, prox)
    assert torch.all(t.pg.ratio == 1.0) and t.pg.clip_fraction == 0.0 and np.isnan(prox[3:]).all()
    t.loss.backward()
    got = disc.w.grad.clone()
    disc.w.grad = None
    s = torch.sigmoid(disc.logits(None, torch.from_numpy(data["candidates"][first])))
    pi = selection_probability(s, torch.from_numpy(data["branch_idx"][first]), cfg.temperature,
                               standardized=cfg.explore == "softmax-z", std_floor=cfg.z_std_floor)
    (-(pi * torch.from_numpy(data["branch_adv"][first]).float()).sum(1).mean()).backward()
    torch.testing.assert_close(got, disc.w.grad)
    kept = prox[first].copy()
    with torch.no_grad():
        disc.w += torch.tensor([1.0, 1.0, -1.0])
    t2 = disc_terms(disc, None, data, np.arange(6), cfg, 0.0, 0, prox)
    np.testing.assert_array_equal(prox[first], kept)
    assert torch.all(t2.pg.ratio[3:] == 1.0) and torch.all((t2.pg.ratio[:3] - 1).abs() > 1e-3)
