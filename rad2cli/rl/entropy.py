"""The adaptive entropy bonus (paper Sec. 3.3.2): β = exp(λ) · 1[H̄ < H̄_target].

H is the Bernoulli entropy of a sigmoid score s: ``H(s) = −s ln s − (1−s) ln(1−s)`` ∈
[0, ln 2]. The bonus is active only while the batch mean H̄ is under the target, and λ
is learned only then, by gradient descent on ``J(λ) = exp(λ) · (H̄ − H̄_target)`` whose
gradient ``exp(λ) · (H̄ − H̄_target)`` is negative in deficit: λ grows until the entropy
recovers (SAC's temperature rule, switched off above target).
"""

from __future__ import annotations

import math

import torch


def bernoulli_entropy(s: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """H(s) elementwise for scores in [0, 1] (clamped away from 0 and 1)."""
    s = s.clamp(eps, 1 - eps)
    return -(s * s.log() + (1 - s) * (1 - s).log())


def entropy_coefficient(lam: float, mean_entropy: float, target: float) -> float:
    """β = exp(λ) when H̄ < target, else 0."""
    return math.exp(lam) if mean_entropy < target else 0.0


def lambda_step(lam: float, mean_entropy: float, target: float, lr: float, lam_max: float = 5.0) -> float:
    """One gradient-descent step of λ on exp(λ)·(H̄ − target), taken only in deficit."""
    if mean_entropy >= target:
        return lam
    grad = math.exp(lam) * (mean_entropy - target)
    return min(lam - lr * grad, lam_max)
