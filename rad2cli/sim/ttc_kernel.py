"""Compiled pieces of the time-to-collision (numba): the logged agents' future boxes
(:meth:`rad2cli.sim.agents.LogAgents.future`, one pass instead of numpy's flat-index
gathers) and the first-overlap search of :func:`rad2cli.sim.collision.time_to_collision`.

Per environment, look-ahead step k = 0, 1, … and agent n: the numpy path's near filter
(centres within the largest possible sum of circumscribed radii in x and in y, valid
boxes only) and then the separating-axis test of ``collision._sat_overlap``, with the same
float64 operations in the same order; the search stops at the first step where it has
found what it needs (the first overlap with any agent, and with the ``subset``'s agents),
where numpy builds every (B, N, L) pair. One difference by construction: numpy sends
4,096 or more near pairs through ``boxes_overlap``'s circle pre-test, which is exact in
real arithmetic, so the answers differ at most for boxes touching to within rounding.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def log_future(pose, size, valid, s, steps, in_clip):
    """Boxes (R, N, L, 5) and validity (R, N, L) of packed agents (pose (S, N, T, 3), size
    (S, N, 2), valid (S, N, T)) of scenes s (R,) at clamped steps (R, L); a step outside
    its clip (in_clip (R, L) False) is invalid."""
    R, L = steps.shape
    N = pose.shape[1]
    boxes = np.empty((R, N, L, 5))
    ok = np.empty((R, N, L), np.bool_)
    for r in range(R):
        c = s[r]
        for n in range(N):
            ln, wd = size[c, n, 0], size[c, n, 1]
            for k in range(L):
                t = steps[r, k]
                boxes[r, n, k, 0] = pose[c, n, t, 0]
                boxes[r, n, k, 1] = pose[c, n, t, 1]
                boxes[r, n, k, 2] = pose[c, n, t, 2]
                boxes[r, n, k, 3] = ln
                boxes[r, n, k, 4] = wd
                ok[r, n, k] = valid[c, n, t] and in_clip[r, k]
    return boxes, ok


@numba.njit(cache=True, nogil=True, error_model="numpy")
def first_overlaps(ego, fut, valid, reach, subset, use_subset):
    """First step (B,) of overlap with any valid agent and with the subset's agents (L when
    none). ego (B, L, 5), fut (B, N, L', 5) with L' ≥ L, valid (B, N, L'), subset (B, N)."""
    B, L = ego.shape[0], ego.shape[1]
    N = fut.shape[1]
    first = np.full(B, L, np.int64)
    first_sub = np.full(B, L, np.int64)
    for b in range(B):
        for k in range(L):
            ax, ay, yaw_a = ego[b, k, 0], ego[b, k, 1], ego[b, k, 2]
            ca, sa = math.cos(yaw_a), math.sin(yaw_a)
            la, wa = 0.5 * ego[b, k, 3], 0.5 * ego[b, k, 4]
            for n in range(N):
                if not valid[b, n, k]:
                    continue
                bx, by = fut[b, n, k, 0], fut[b, n, k, 1]
                if not (abs(bx - ax) <= reach and abs(by - ay) <= reach):
                    continue
                if first[b] < L and not (use_subset and first_sub[b] == L and subset[b, n]):
                    continue  # nothing more to learn from this pair
                yaw_b = fut[b, n, k, 2]
                cb, sb = math.cos(yaw_b), math.sin(yaw_b)
                lb, wb = 0.5 * fut[b, n, k, 3], 0.5 * fut[b, n, k, 4]
                dx, dy = bx - ax, by - ay
                cd = abs(ca * cb + sa * sb)
                sd = abs(ca * sb - sa * cb)
                if (abs(dx * ca + dy * sa) <= la + lb * cd + wb * sd
                        and abs(dy * ca - dx * sa) <= wa + lb * sd + wb * cd
                        and abs(dx * cb + dy * sb) <= lb + la * cd + wa * sd
                        and abs(dy * cb - dx * sb) <= wb + la * sd + wa * cd):
                    if first[b] == L:
                        first[b] = k
                    if use_subset and subset[b, n] and first_sub[b] == L:
                        first_sub[b] = k
            if first[b] < L and (not use_subset or first_sub[b] < L):
                break
    return first, first_sub
