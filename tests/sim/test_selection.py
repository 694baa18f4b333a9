"""Candidate selection rules: their distributions by hand, the one-uniform inverse-CDF draw,
and the validation of a rule."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rad2cli.sim.selection import ARGMAX, SELECTORS, UNIFORM, Selector, as_selector, standardize


def test_rules_and_their_validation():
    assert SELECTORS == ("argmax", "uniform", "softmax", "softmax-z")
    assert Selector() == ARGMAX and ARGMAX.rule == "argmax" and UNIFORM.rule == "uniform"
    assert Selector().temperature == 0.1
    with pytest.raises(ValueError, match="selection rule must be one of"):
        Selector("greedy")
    with pytest.raises(ValueError, match="temperature"):
        Selector("softmax", 0.0)
    assert as_selector("random") == UNIFORM and as_selector("softmax").rule == "softmax"
    s = Selector("softmax-z", 0.25)
    assert as_selector(s) is s


def test_probabilities_by_hand():
    scores = np.array([[0.0, np.log(2.0), np.log(3.0)], [1.0, 3.0, 3.0]])
    np.testing.assert_allclose(Selector("softmax", 1.0).probabilities(scores[:1]), [[1 / 6, 2 / 6, 3 / 6]])
    assert Selector("argmax").probabilities(scores).tolist() == [[0, 0, 1], [0, 1, 0]]  # ties: the first
    np.testing.assert_allclose(Selector("uniform").probabilities(scores), np.full((2, 3), 1 / 3))
    # τ → small: softmax approaches argmax; softmax-z of any affine transform of the scores is the same
    np.testing.assert_allclose(Selector("softmax", 1e-3).probabilities(scores[:1]), [[0, 0, 1]], atol=1e-12)
    z = Selector("softmax-z", 0.5)
    np.testing.assert_allclose(z.probabilities(scores), z.probabilities(10 * scores - 4), rtol=1e-5)
    zs = (scores[1] - scores[1].mean()) / scores[1].std()  # (−√2, 1/√2, 1/√2)
    want = np.exp(zs / 0.5) / np.exp(zs / 0.5).sum()
    np.testing.assert_allclose(z.probabilities(scores)[1], want, rtol=1e-5)


def test_one_uniform_per_decision_picks_by_the_inverse_cdf():
    """u in [0, 1) picks the first candidate whose cumulative probability exceeds u; the
    returned probability is the rule's for that candidate."""
    soft = Selector("softmax", 1.0)
    scores = np.tile([0.0, np.log(2.0), np.log(3.0)], (5, 1))  # p = 1/6, 1/3, 1/2: cdf 1/6, 1/2, 1
    chosen, prob = soft(scores, np.array([0.0, 0.1, 0.3, 0.6, 0.999999]))
    assert chosen.tolist() == [0, 0, 1, 2, 2]
    np.testing.assert_allclose(prob, [1 / 6, 1 / 6, 1 / 3, 1 / 2, 1 / 2])
    chosen, prob = UNIFORM(np.zeros((4, 4)), np.array([0.0, 0.24, 0.49, 0.99]))
    assert chosen.tolist() == [0, 0, 1, 3] and prob.tolist() == [0.25] * 4
    chosen, prob = ARGMAX(np.array([[0.2, 0.9, 0.1]]), np.array([0.0]))  # the draw does not matter
    assert chosen.tolist() == [1] and prob.tolist() == [1.0]
    chosen, _ = UNIFORM(np.zeros((1, 3)), np.array([1.0]))  # u = 1 (never drawn): still a valid index
    assert chosen.tolist() == [2]


def test_standardize_numpy_and_torch_agree():
    s = np.array([[1.0, 2.0, 3.0, 6.0], [5.0, 5.0, 5.0, 5.0]])
    z = standardize(s)
    np.testing.assert_allclose(z[0], (s[0] - 3.0) / (np.sqrt(3.5) + 1e-6))
    assert np.all(z[1] == 0)  # equal scores: all 0, no division by zero
    np.testing.assert_allclose(standardize(torch.tensor(s)).numpy(), z, rtol=1e-12)  # population std in both


def test_std_floor_keeps_near_equal_scores_near_uniform():
    s = np.array([[0.50, 0.51], [0.2, 0.8]])  # spreads (population std) 0.005 and 0.3
    z = standardize(s, std_floor=0.05)
    np.testing.assert_allclose(z[0], [-0.1, 0.1], rtol=1e-4)  # ∓0.005 / 0.05, not ∓1
    np.testing.assert_allclose(z[1], [-1.0, 1.0], rtol=1e-4)  # spread above the floor: unchanged
    assert np.array_equal(standardize(s, std_floor=0.0), standardize(s))
    np.testing.assert_allclose(standardize(torch.tensor(s), std_floor=0.05).numpy(), z, rtol=1e-12)
    p = Selector("softmax-z", 0.25, std_floor=0.05).probabilities(s)
    np.testing.assert_allclose(p[0], [1 / (1 + np.exp(0.8)), 1 / (1 + np.exp(-0.8))], rtol=1e-4)  # z/τ = ∓0.4
    np.testing.assert_allclose(Selector("softmax-z", 0.25).probabilities(s)[0], [1 / (1 + np.exp(8)), 1 / (1 + np.exp(-8))],
                               rtol=3e-3)  # z/τ = ∓4 without the floor (eps in the std: 2e-4 of z)
    with pytest.raises(ValueError, match="std_floor"):
        Selector("softmax-z", 0.25, std_floor=-1.0)
