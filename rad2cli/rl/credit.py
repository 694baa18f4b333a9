"""Which decisions of a safety rollout its advantage is credited to (``--credit-window``).

r_coll = min_t (T_t − T_max) is decided at one step of each rollout, the critical step
(:func:`rad2cli.sim.rewards.critical_step`). The paper credits A_i to every decision point
K_i of the rollout; on whole clips of 100–200 steps that spreads one outcome over 13–25
latched choices, and we measured the chosen candidate's travel and its advantage to be
uncorrelated (|r| ≤ 0.03, README "Joint RL"). With a window of W steps, a group's
advantages train only the decisions whose latched interval [s, s + H_reuse) overlaps
[first critical step − W, last critical step] of the group's rollouts: every rollout of
the group at the same clip times (a group starts from one state on one decision grid),
so the choices compared are those made where the outcomes differed. Decisions after the
last critical step cannot have caused it, and those long before it barely did.

Groups whose rewards are not r_coll (efficiency clips under ``--reward-mix objective``:
r_eff is read at the end of the rollout) and groups with no critical step keep every
decision.
"""

from __future__ import annotations

import numpy as np


def credit_window(dec_env: np.ndarray, dec_step: np.ndarray, group: np.ndarray, critical: np.ndarray,
                  applies: np.ndarray, h_reuse: int, before_steps: int) -> np.ndarray:
    """(D,) bool: decision d (of environment ``dec_env`` (D,), taken at clip step
    ``dec_step`` (D,)) is credited.

    group (B,): each environment's group label; critical (B,): its critical step (−1:
    none); applies (B,) bool: its reward is r_coll, so the window applies; h_reuse:
    latched steps per decision; before_steps: W, steps before the group's first
    critical step still credited.
    """
    dec_env = np.asarray(dec_env, np.int64)
    dec_step = np.asarray(dec_step, np.int64)
    _, g = np.unique(np.asarray(group), return_inverse=True)
    critical = np.asarray(critical, np.int64)
    has = critical >= 0
    n = g.max() + 1 if len(g) else 0
    big = np.iinfo(np.int64).max
    first = np.full(n, big)
    last = np.full(n, -1)
    np.minimum.at(first, g[has], critical[has])
    np.maximum.at(last, g[has], critical[has])
    ge = g[dec_env]
    windowed = np.asarray(applies, bool)[dec_env] & (last[ge] >= 0)
    lo = np.where(windowed, first[ge] - before_steps, 0)
    inside = (dec_step + h_reuse > lo) & (dec_step <= last[ge])
    return ~windowed | inside
