"""Compiled pose lookup along the agents' logged paths (numba) for
:meth:`rad2cli.sim.agents.IDMAgents._at_arc`.

numpy copies each environment's whole (N, T) arc-length table and (N, T, 3) logged poses
(about 9 MB at B = 64, N = 22, T = 198) and searches them as one array made monotonic by
a per-row offset, at every step and every TTC look-ahead. This kernel reads the rows in
place and searches each row on its own, but compares ``s + offset`` with ``q + offset``
exactly as numpy does (the same offsets, the same float64 sums), so it finds the same
segment, and interpolates with numpy's operations: the poses are identical.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, error_model="numpy")
def at_arc(s_log, s_top, log_pose, rows, arc):
    """xy (R, N, Q, 2) and yaw (R, N, Q) at arc lengths arc (R, N, Q) along the logged paths
    (s_log (B, N, T) nondecreasing arc length, s_top (B,) its largest value per row (at
    least 0), log_pose (B, N, T, 3)) of rows (R,)."""
    R, N, Q = arc.shape
    T = s_log.shape[2]
    top = 0.0  # numpy's flat.max(initial=0.0) over the selected rows
    for r in range(R):
        top = max(top, s_top[rows[r]])
    step = top + 10.0
    xy = np.empty((R, N, Q, 2))
    yaw = np.empty((R, N, Q))
    for r in range(R):
        b = rows[r]
        for n in range(N):
            off = float(r * N + n) * step
            last = s_log[b, n, T - 1]
            for i in range(Q):
                q = min(arc[r, n, i], last)
                x = q + off
                lo, hi = 0, T  # count of k with s_log + off <= x (searchsorted side="right")
                while lo < hi:
                    mid = (lo + hi) // 2
                    if s_log[b, n, mid] + off <= x:
                        lo = mid + 1
                    else:
                        hi = mid
                j = min(max(lo - 1, 0), T - 2)
                s0, s1 = s_log[b, n, j], s_log[b, n, j + 1]
                w = min(max((q - s0) / max(s1 - s0, 1e-9), 0.0), 1.0)
                xy[r, n, i, 0] = log_pose[b, n, j, 0] * (1 - w) + log_pose[b, n, j + 1, 0] * w
                xy[r, n, i, 1] = log_pose[b, n, j, 1] * (1 - w) + log_pose[b, n, j + 1, 1] * w
                y0 = log_pose[b, n, j, 2]
                if (s1 - s0) > 1e-6:  # a stop's end point keeps the pose it had there
                    d = (log_pose[b, n, j + 1, 2] - y0 + math.pi) % (2.0 * math.pi) - math.pi
                    yaw[r, n, i] = y0 + d * w
                else:
                    yaw[r, n, i] = y0
    return xy, yaw
