"""Rollout rewards of the paper (Sec. 3.3.2), numpy, batched over B rollouts.

- Safety: ``r_coll = min_{1≤t≤L} (T_t − T_max)`` ∈ [−T_max, 0], with T_t the per-step
  time-to-collision capped at T_max and T_t = 0 on a collision step. t = 0 (the logged
  initial state, shared by every rollout of a clip) is excluded: it says nothing about
  the policy and would give a whole group the same floor.
- Efficiency: ``r_eff = min(ρ − ρ_low, 0) + min(ρ_high − ρ, 0) + 1`` with ρ the ego
  progress ratio (``metrics.progress_ratio``): 1 inside [ρ_low, ρ_high], falling
  linearly (slope 1) on both sides. ρ is clipped to [0, ``rho_cap``] first, so r_eff ∈
  [−ρ_low + 1, 1] = [−0.05, 1] at the defaults: an ego that races far ahead of a
  waiting expert is penalised (r_eff 0.1 at ρ = 2) but on the same scale as a sluggish
  one, never below r_coll's range.
- Total: ``w_coll · r_coll + w_eff · r_eff``.
- Off the road (not in the paper, whose simulator has no drivable area to leave): with
  ``RewardConfig.off_road_fails`` a step off the drivable area counts like a collision
  step (T_t = 0), so r_coll cannot be raised by swerving off the road around a conflict.

T_max is the simulator's (``EnvConfig.t_max_s``, carried by the rollout result): one
value for the TTC the simulator measures and the reward built from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RewardConfig:
    """Reward constants (paper defaults)."""

    rho_low: float = 1.05
    """Lower edge of the target progress window (ratio to the expert)."""
    rho_high: float = 1.10
    """Upper edge of the target progress window."""
    rho_cap: float = 2.0
    """ρ is clipped to [0, rho_cap] inside r_eff (keeps r_eff bounded)."""
    w_coll: float = 1.0
    """Weight of r_coll in the total."""
    w_eff: float = 1.0
    """Weight of r_eff in the total."""
    off_road_fails: bool = False
    """A step off the drivable area counts as T_t = 0 in r_coll, like a collision step
    (False: the paper's reward, which sees only TTC)."""

    def __post_init__(self):
        if not 0 < self.rho_low <= self.rho_high < self.rho_cap:
            raise ValueError("need 0 < rho_low <= rho_high < rho_cap")


def r_coll(ttc: np.ndarray, mask: np.ndarray | None = None, t_max_s: float = 3.0, collided: np.ndarray | None = None) -> np.ndarray:
    """Safety reward (B,) from per-step TTC (B, L) in seconds over steps t = 1..L.

    mask (B, L): True for real steps; collided (B, L): steps in collision (count as
    T_t = 0). TTC is capped at ``t_max_s``; a rollout with no real step gets 0.
    """
    return _worst(_margin_ttc(ttc, mask, t_max_s, collided), t_max_s)[0]


def critical_step(ttc: np.ndarray, mask: np.ndarray | None = None, t_max_s: float = 3.0,
                  collided: np.ndarray | None = None) -> np.ndarray:
    """The step (B,) at which :func:`r_coll` is attained: the first of the rollout's
    smallest capped TTC; −1 where the TTC never drops under ``t_max_s`` (r_coll = 0,
    no step is to blame). Same arguments as :func:`r_coll`."""
    return _worst(_margin_ttc(ttc, mask, t_max_s, collided), t_max_s)[1]


def _margin_ttc(ttc, mask, t_max_s, collided) -> np.ndarray:
    t = np.minimum(np.asarray(ttc, dtype=np.float64), t_max_s)
    if collided is not None:
        t = np.where(np.asarray(collided, bool), 0.0, t)
    if mask is not None:
        t = np.where(np.asarray(mask, bool), t, t_max_s)
    return t


def _worst(t: np.ndarray, t_max_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(r_coll, critical step) of capped, masked TTC (B, L)."""
    if t.shape[-1] == 0:
        return np.zeros(t.shape[:-1]), np.full(t.shape[:-1], -1, np.int64)
    low = t.min(-1)
    return low - t_max_s, np.where(low < t_max_s, t.argmin(-1), -1).astype(np.int64)


def r_eff(rho: np.ndarray, rho_low: float = 1.05, rho_high: float = 1.10, rho_cap: float = 2.0) -> np.ndarray:
    """Efficiency reward of the progress ratio ρ (B,): in [1 − ρ_low, 1], equal to 1 on [ρ_low, ρ_high]."""
    rho = np.clip(np.asarray(rho, dtype=np.float64), 0.0, rho_cap)
    return np.minimum(rho - rho_low, 0.0) + np.minimum(rho_high - rho, 0.0) + 1.0


def combine(rc: np.ndarray, re: np.ndarray, cfg: RewardConfig = RewardConfig()) -> dict[str, np.ndarray]:
    return {"r_coll": rc, "r_eff": re, "total": cfg.w_coll * rc + cfg.w_eff * re}


def mix_by_objective(rewards: dict[str, np.ndarray], safety: np.ndarray, mix: str = "sum",
                     collided: np.ndarray | None = None, eff_collision_penalty: float = 0.0) -> np.ndarray:
    """The reward each rollout (B,) is ranked by: ``rewards["total"]`` ("sum") or, by the
    clip's curated objective, r_coll where ``safety`` (B,) is True and r_eff elsewhere
    ("objective"), less ``eff_collision_penalty`` for an efficiency rollout that
    ``collided`` (B,)."""
    if mix == "sum":
        return rewards["total"]
    if mix != "objective":
        raise ValueError("mix must be 'sum' or 'objective'")
    safety = np.asarray(safety, bool)
    eff = rewards["r_eff"]
    if eff_collision_penalty and collided is not None:
        eff = eff - eff_collision_penalty * np.asarray(collided, bool)
    return np.where(safety, rewards["r_coll"], eff)


def step_margins(result, off_road_fails: bool = False) -> np.ndarray:
    """(B, T) the capped TTC r_coll is the minimum of (s, in [0, T_max]): NaN and the
    steps outside ``result.step_mask`` read as T_max, so ``step_margins(r).min(1) − T_max``
    is :func:`rollout_rewards`' r_coll; with ``off_road_fails`` the steps off the drivable
    area (``result.step_off_road``) read as 0."""
    ttc = np.nan_to_num(result.ttc, nan=result.t_max_s)
    if off_road_fails and result.step_off_road is None:
        raise ValueError("off_road_fails needs the per-step off-road record (step_off_road)")
    return _margin_ttc(ttc, result.step_mask, result.t_max_s, result.step_off_road if off_road_fails else None)


def rollout_rewards(result, cfg: RewardConfig = RewardConfig()) -> dict[str, np.ndarray]:
    """{"r_coll", "r_eff", "total", "rho", "critical_step"} (B,) of a finished rollout
    (``env.RolloutResult``); ``critical_step`` is the clip step r_coll is attained at
    (:func:`critical_step`, −1: none).

    The one place rewards are computed from a rollout: TTC over the simulated steps
    after the start (``result.step_mask``), T_max from the simulator, ρ from
    ``metrics.progress_ratio``.
    """
    from rad2cli.sim.metrics import progress_ratio

    rho = progress_ratio(result.progress, result.expert_progress)
    rc, crit = _worst(step_margins(result, cfg.off_road_fails), result.t_max_s)
    out = combine(rc, r_eff(rho, cfg.rho_low, cfg.rho_high, cfg.rho_cap), cfg)
    out["rho"] = rho
    out["critical_step"] = crit
    return out
