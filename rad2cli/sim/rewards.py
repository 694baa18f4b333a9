"""Rollout rewards of the paper (Sec. 3.3.2), numpy, batched over B rollouts.

- Safety: ``r_coll = min_{1≤t≤L} (T_t − T_max)`` ∈ [−T_max, 0], with T_t the per-step
  time-to-collision capped at T_max and T_t = 0 on a collision step.
- Efficiency: ``r_eff = min(ρ − ρ_low, 0) + min(ρ_high − ρ, 0) + 1`` with ρ the ego
  progress ratio (``metrics.progress_ratio``): 1 inside [ρ_low, ρ_high], falling
  linearly (slope 1) on both sides.
- Total: ``w_coll · r_coll + w_eff · r_eff``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RewardConfig:
    """Reward constants (paper defaults)."""

    t_max_s: float = 3.0
    """TTC safety horizon T_max (s)."""
    rho_low: float = 1.05
    """Lower edge of the target progress window (ratio to the expert)."""
    rho_high: float = 1.10
    """Upper edge of the target progress window."""
    w_coll: float = 1.0
    """Weight of r_coll in the total."""
    w_eff: float = 1.0
    """Weight of r_eff in the total."""


def r_coll(ttc: np.ndarray, mask: np.ndarray | None = None, t_max_s: float = 3.0, collided: np.ndarray | None = None) -> np.ndarray:
    """Safety reward (B,) from per-step TTC (B, L) in seconds.

    mask (B, L): True for real steps; collided (B, L): steps in collision (count as
    T_t = 0). TTC is capped at ``t_max_s``; a rollout with no real step gets 0.
    """
    t = np.minimum(np.asarray(ttc, dtype=np.float64), t_max_s)
    if collided is not None:
        t = np.where(np.asarray(collided, bool), 0.0, t)
    if mask is not None:
        t = np.where(np.asarray(mask, bool), t, t_max_s)
    if t.shape[-1] == 0:
        return np.zeros(t.shape[:-1])
    return t.min(-1) - t_max_s


def r_eff(rho: np.ndarray, rho_low: float = 1.05, rho_high: float = 1.10) -> np.ndarray:
    """Efficiency reward of the progress ratio ρ (B,): ≤ 1, equal to 1 on [ρ_low, ρ_high]."""
    rho = np.asarray(rho, dtype=np.float64)
    return np.minimum(rho - rho_low, 0.0) + np.minimum(rho_high - rho, 0.0) + 1.0


def rollout_rewards(
    ttc: np.ndarray,
    rho: np.ndarray,
    cfg: RewardConfig = RewardConfig(),
    mask: np.ndarray | None = None,
    collided: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """{"r_coll", "r_eff", "total"} (B,) for rollouts with per-step TTC (B, L) and ρ (B,)."""
    rc = r_coll(ttc, mask, cfg.t_max_s, collided)
    re = r_eff(rho, cfg.rho_low, cfg.rho_high)
    return {"r_coll": rc, "r_eff": re, "total": cfg.w_coll * rc + cfg.w_eff * re}
