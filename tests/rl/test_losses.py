"""rad2cli.rl.losses against hand-computed answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rad2cli.rl.losses import clipped_objective


@pytest.mark.parametrize("adv, old, new, expect", [
    (1.0, 0.5, 0.55, 1.1),     # inside the clip range, A > 0: rho A
    (1.0, 0.5, 0.75, 1.2),     # above 1 + eps, A > 0: clipped at 1.2
    (1.0, 0.5, 0.25, 0.5),     # below 1 - eps, A > 0: the min keeps rho A = 0.5 (no clipping benefit)
    (-1.0, 0.5, 0.75, -1.5),   # A < 0, rho above the range: min picks rho A = -1.5
    (-1.0, 0.5, 0.25, -0.8),   # A < 0, rho below the range: clipped at (1 - eps) A = -0.8
])
def test_clipped_objective_both_signs(adv, old, new, expect):
    out = clipped_objective(torch.tensor([new]), torch.tensor([old]), torch.tensor([adv]), clip_eps=0.2)
    assert out.objective == pytest.approx(expect)
    assert float(out.loss) == pytest.approx(-expect)
    assert out.clip_fraction == (0.0 if abs(new / old - 1) <= 0.2 else 1.0)


def test_clipped_objective_weights_and_gradients():
    new = torch.tensor([0.5, 0.5, 0.5], requires_grad=True)
    out = clipped_objective(new, torch.tensor([0.5, 0.5, 0.5]), torch.tensor([1.0, -1.0, 3.0]),
                            torch.tensor([0.5, 0.5, 1.0]), clip_eps=0.2, beta=0.0)
    assert out.objective == pytest.approx((0.5 * 1 - 0.5 * 1 + 1.0 * 3) / 2.0)
    out.loss.backward()
    # d(-J)/ds_new = -w A / s_old / sum(w)
    np.testing.assert_allclose(new.grad.numpy(), [-0.5, 0.5, -3.0], atol=1e-6)
    assert out.approx_kl == pytest.approx(0.0, abs=1e-9)
    ent = clipped_objective(torch.tensor([0.5]), torch.tensor([0.5]), torch.tensor([0.0]), beta=2.0)
    assert float(ent.loss) == pytest.approx(-2.0 * math.log(2))


def test_selection_probability_is_the_softmax_of_the_chosen_and_ignores_a_shared_shift():
    from rad2cli.rl.losses import selection_probability

    s = torch.tensor([[0.2, 0.4, 0.6], [0.5, 0.5, 0.5]])
    p = selection_probability(s, torch.tensor([2, 0]), temperature=0.1)
    e = np.exp(np.array([0.2, 0.4, 0.6]) / 0.1)
    np.testing.assert_allclose(p.numpy(), [e[2] / e.sum(), 1 / 3], rtol=1e-6)
    # a state value (the same shift for all M candidates) leaves the policy unchanged
    np.testing.assert_allclose(selection_probability(s + 0.3, torch.tensor([2, 0]), 0.1).numpy(), p.numpy(), rtol=1e-5)
    # and gets no gradient: d pi / d s sums to zero over a decision's candidates
    x = s.clone().requires_grad_(True)
    selection_probability(x, torch.tensor([2, 0]), 0.1).sum().backward()
    np.testing.assert_allclose(x.grad.sum(1).numpy(), [0.0, 0.0], atol=1e-6)
    assert x.grad[0, 2] > 0 > x.grad[0, 0]
    # several candidates per decision: each one's probability
    both = selection_probability(s, torch.tensor([[2, 0], [1, 1]]), temperature=0.1)
    np.testing.assert_allclose(both.numpy(), [[e[2] / e.sum(), e[0] / e.sum()], [1 / 3, 1 / 3]], rtol=1e-6)


def test_group_objective_is_the_expected_policy_gradient_over_all_candidates():
    """With every candidate branched (K = M, masses = π_old) and fresh ratios, the clipped
    term's gradient is that of E_π[A] = Σ_k π_k A_k: ∂J/∂s_j = π_j (A_j − Σ_k π_k A_k) / τ."""
    from rad2cli.rl.branch import group_masses
    from rad2cli.rl.losses import selection_probability

    tau = 0.5
    s = torch.tensor([[0.1, 0.7, 0.3, 0.9]], dtype=torch.float64, requires_grad=True)
    idx = torch.tensor([[2, 0, 1, 3]])  # the chosen one first, the rest in any order
    new = selection_probability(s, idx, tau)
    old = new.detach().clone()
    adv = torch.tensor([[1.0, -2.0, 0.5, 0.25]], dtype=torch.float64)
    mass = torch.from_numpy(group_masses(old.numpy(), 4))
    out = clipped_objective(new, old, adv, clip_eps=0.2, mass=mass)
    out.loss.backward()
    p = torch.softmax(s.detach() / tau, 1)[0].numpy()
    a = np.zeros(4)
    a[idx[0].numpy()] = adv[0].numpy()
    expect = p * (a - (p * a).sum()) / tau
    np.testing.assert_allclose(-s.grad[0].numpy(), expect, rtol=1e-10)
    assert out.objective == pytest.approx(float((p * a).sum())) and out.clip_fraction == 0.0
    assert out.ratio.shape == (1,) and float(out.ratio[0]) == pytest.approx(1.0)


def test_group_objective_clips_each_candidate_and_sums_by_mass():
    # decision 0: candidate 0 inside the range (ρ = 1.1, A = 1), candidate 1 above it with A > 0 (clipped at 1.2)
    # decision 1: one candidate with A < 0 below the range, clipped at 0.8·A; its second has mass 0
    new = torch.tensor([[0.55, 0.3], [0.25, 0.2]])
    old = torch.tensor([[0.5, 0.2], [0.5, 0.2]])
    adv = torch.tensor([[1.0, 2.0], [-1.0, 5.0]])
    mass = torch.tensor([[0.75, 0.25], [1.0, 0.0]])
    out = clipped_objective(new, old, adv, torch.tensor([1.0, 3.0]), clip_eps=0.2, mass=mass)
    l0 = 0.75 * 1.1 * 1.0 + 0.25 * 1.2 * 2.0
    l1 = 1.0 * 0.8 * -1.0
    assert out.objective == pytest.approx((1.0 * l0 + 3.0 * l1) / 4.0)
    # the clip fraction counts candidates by w·mass: 0.25·0.25 (decision 0's second) + 0.75 (decision 1's first)
    assert out.clip_fraction == pytest.approx(0.25 * 0.25 + 0.75)
    np.testing.assert_allclose(out.ratio.numpy(), [1.1, 0.5], rtol=1e-6)
    np.testing.assert_allclose(out.pg_rows.detach().numpy(), [-l0 / 4.0, -3.0 * l1 / 4.0], rtol=1e-6)


def test_softmax_z_exploration_is_scale_free_and_matches_its_training_probability():
    from rad2cli.rl.losses import selection_probability
    from rad2cli.sim.selection import Selector

    s = np.array([[0.50, 0.51, 0.52, 0.53]])
    sel = Selector("softmax-z", 0.5)
    z = (s - s.mean()) / s.std()
    want = np.exp(z / 0.5) / np.exp(z / 0.5).sum()
    np.testing.assert_allclose(sel.probabilities(s), want, rtol=1e-3)  # eps in the std
    # hundredths or tenths apart: the same preference (plain softmax would differ by e^(0.27/τ))
    np.testing.assert_allclose(sel.probabilities(0.1 + 10 * (s - 0.5)), want, rtol=1e-3)
    assert want[0, 3] > 0.5  # near-greedy at τ = 0.5 with four candidates
    p = selection_probability(torch.from_numpy(s).float(), torch.tensor([3]), 0.5, standardized=True)
    assert float(p) == pytest.approx(want[0, 3], rel=1e-3)


def test_std_floor_is_the_same_in_exploration_and_in_the_ratio():
    """Collection's behaviour probability and the update's fresh probability agree with a
    floor too (ratio 1 before any step), and the floor bounds the gradient of an undecided
    decision: d log π / d s scales as 1/(τσ), σ replaced by the floor."""
    from rad2cli.rl.losses import selection_probability
    from rad2cli.sim.selection import Selector

    s = np.array([[0.500, 0.502, 0.501, 0.499], [0.1, 0.9, 0.4, 0.6]])
    chosen = torch.tensor([1, 3])
    for floor in (0.0, 0.05):
        behaviour = Selector("softmax-z", 0.25, std_floor=floor).probabilities(s)[[0, 1], [1, 3]]
        fresh = selection_probability(torch.from_numpy(s), chosen, 0.25, standardized=True, std_floor=floor)
        np.testing.assert_allclose(fresh.numpy(), behaviour, rtol=1e-9)
    grads = {}
    for floor in (0.0, 0.05):
        x = torch.from_numpy(s[:1]).requires_grad_(True)  # the runner-up chosen: σ ≈ 0.0011
        torch.log(selection_probability(x, torch.tensor([0]), 0.25, standardized=True, std_floor=floor)).backward()
        grads[floor] = float(x.grad.abs().max())
    # with the floor |d log π / d s| ≤ 2 / (τ · floor) = 160; without it, 1/σ-sized
    assert grads[0.05] < 2 / (0.25 * 0.05) < 10 * 160 < grads[0.0]
