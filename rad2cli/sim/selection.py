"""Candidate selection: which of a planner's M candidates an environment executes.

A selector maps scores (P, M) of the P environments deciding and one uniform draw per
environment (P,) to the chosen index (P,) and the probability (P,) with which the
selection rule picks it (the behaviour probability RL needs). Drawing exactly one
uniform number per decision per environment, whatever the rule, keeps each
environment's random stream independent of the others and of the batching.

- ``argmax``: the highest score (probability 1; ties: the first).
- ``uniform``: any candidate with probability 1/M (the paper's imitation baseline:
  the generator with a randomly chosen candidate).
- ``softmax``: p_m ∝ exp((s_m − max s) / τ) — exploration around the scorer's
  preference; τ → 0 is argmax, τ → ∞ uniform. For discriminator scores in [0, 1], τ =
  0.1 makes a 0.1 score gap an e-fold preference.
- ``softmax-z``: p_m ∝ exp(z_m / τ) with z the scores standardised over the decision's
  M candidates (z = (s − mean) / std): the same greediness whatever the scores' spread,
  so exploration stays close to the argmax rule that is evaluated even while D's scores
  still differ by hundredths (τ = 0.25, rad2 rl's default: the chosen candidate had 0.29–0.38 of the mass).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SELECTORS = ("argmax", "uniform", "softmax", "softmax-z")


def standardize(scores, eps: float = 1e-6, std_floor: float = 0.0):
    """Scores (P, M) standardised per row: (s − mean) / (max(std, std_floor) + eps) (numpy
    or torch). ``std_floor`` > 0 stops a row whose scores barely differ from being blown up
    to unit spread."""
    numpy = isinstance(scores, np.ndarray)
    mean = scores.mean(1, keepdims=True) if numpy else scores.mean(1, keepdim=True)
    std = scores.std(1, keepdims=True) if numpy else scores.std(1, unbiased=False, keepdim=True)
    if std_floor > 0:
        std = np.maximum(std, std_floor) if numpy else std.clamp_min(std_floor)
    return (scores - mean) / (std + eps)


def _sample(p: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Inverse-CDF draw (P,) from row distributions p (P, M) with uniforms u (P,)."""
    c = np.cumsum(p, 1)
    return np.minimum((c < (u * c[:, -1])[:, None]).sum(1), p.shape[1] - 1)


@dataclass(frozen=True)
class Selector:
    """A selection rule (see the module docstring)."""

    rule: str = "argmax"
    """argmax, uniform or softmax."""
    temperature: float = 0.1
    """τ of the softmax rule (score units; z units for softmax-z)."""
    std_floor: float = 0.0
    """softmax-z only: the scores' spread is taken as at least this (score units), so a
    decision whose candidates' scores barely differ is drawn nearly uniformly instead of as
    greedily as a decided one (0: the plain standardisation)."""

    def __post_init__(self):
        if self.rule not in SELECTORS:
            raise ValueError(f"selection rule must be one of {SELECTORS}, not {self.rule!r}")
        if not self.temperature > 0:
            raise ValueError("softmax temperature must be positive")
        if not self.std_floor >= 0:
            raise ValueError("std_floor must be at least 0")

    def probabilities(self, scores: np.ndarray) -> np.ndarray:
        """Selection distribution (P, M) over candidates."""
        scores = np.asarray(scores, np.float64)
        P, M = scores.shape
        if self.rule == "uniform":
            return np.full((P, M), 1.0 / M)
        if self.rule == "argmax":
            p = np.zeros((P, M))
            p[np.arange(P), np.argmax(scores, 1)] = 1.0
            return p
        if self.rule == "softmax-z":
            scores = standardize(scores, std_floor=self.std_floor)
        z = np.exp((scores - scores.max(1, keepdims=True)) / self.temperature)
        return z / z.sum(1, keepdims=True)

    def __call__(self, scores: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(chosen (P,), probability of the chosen (P,)) for scores (P, M) and uniforms u (P,)."""
        p = self.probabilities(scores)
        chosen = np.argmax(p, 1) if self.rule == "argmax" else _sample(p, np.asarray(u, np.float64))
        return chosen, p[np.arange(len(chosen)), chosen]


ARGMAX, UNIFORM = Selector("argmax"), Selector("uniform")


def as_selector(select) -> Selector:
    """A Selector from a Selector or a rule name ("random" is accepted for "uniform")."""
    if isinstance(select, Selector):
        return select
    return Selector("uniform" if select == "random" else select)
