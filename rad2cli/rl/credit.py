"""Which decisions of a safety rollout its advantage is credited to (``--credit-window``).

r_coll = min_t (T_t − T_max) is decided at one step of each rollout, the critical step
(:func:`rad2cli.sim.rewards.critical_step`). The paper credits A_i to every decision point
K_i of the rollout; on whole clips of 100–200 steps that spreads one outcome over 13–25
latched choices, and we measured the chosen candidate's travel and its advantage to be
uncorrelated (|r| ≤ 0.03, README "Joint RL"). With a window of W steps, a rollout's
advantage trains only the decisions whose latched interval [s, s + H_reuse) overlaps
[c − W, c], c its own critical step: the choices that led to its worst moment. A rollout
that never came under T_max (r_coll = 0, the best a group can score) has no worst
moment of its own; its decisions are credited over [first critical step − W, last
critical step] of its group, the clip times where its rivals went wrong (a group starts
from one state on one decision grid, so those times are comparable). Decisions after
the critical step cannot have caused it, and those long before it barely did.

Rollouts whose reward is not r_coll (efficiency clips under ``--reward-mix objective``:
r_eff is read at the end of the rollout) and groups with no critical step keep every
decision; under ``--reward-mix sum`` every reward holds r_coll and the window applies to
all (its r_eff part then trains only the windowed decisions too).
"""

from __future__ import annotations

import numpy as np


def credit_window(dec_env: np.ndarray, dec_step: np.ndarray, group: np.ndarray, critical: np.ndarray,
                  applies: np.ndarray, h_reuse: int, before_steps: int) -> np.ndarray:
    """(D,) bool: decision d (of environment ``dec_env`` (D,), taken at clip step
    ``dec_step`` (D,)) is credited.

    group (B,): each environment's group label; critical (B,): its critical step (−1:
    none); applies (B,) bool: its reward is r_coll, so the window applies; h_reuse:
    latched steps per decision; before_steps: W, steps before the critical step still
    credited.
    """
    dec_env = np.asarray(dec_env, np.int64)
    dec_step = np.asarray(dec_step, np.int64)
    labels, g = np.unique(np.asarray(group), return_inverse=True)
    critical = np.asarray(critical, np.int64)
    has = critical >= 0
    first = np.full(len(labels), np.iinfo(np.int64).max)  # no critical step: never windowed, see below
    last = np.full(len(labels), -1)
    np.minimum.at(first, g[has], critical[has])
    np.maximum.at(last, g[has], critical[has])
    lo = np.where(has, critical, first[g])[dec_env]  # (D,) a rollout's own window, else its group's
    hi = np.where(has, critical, last[g])[dec_env]
    windowed = np.asarray(applies, bool)[dec_env] & (hi >= 0)
    return ~windowed | ((dec_step + h_reuse > lo - before_steps) & (dec_step <= hi))
