"""Compiled agent-history features of :func:`rad2cli.sim.observation.agent_features` (numba).

Once the nearest agents are chosen, each environment's (Na, Th) history is gathered and
turned into the ego frame. numpy does it in a dozen passes over (B, Na, Th) temporaries
(about 2.5 ms at B = 64, Na = 16, Th = 11 on a 2 GHz EPYC); this is one pass, with the
numpy code's float64 operations in the same order, so the features are identical
(``tests/sim/test_observation.py`` compares them).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, error_model="numpy")
def agent_history(a_pose, a_vel, a_valid, a_size, rows, idx, present, step, ego_pose, history_steps):
    """feats (B, Na, Th, 8) per AGENT_FEATURES, times the mask, and mask (B, Na, Th) of
    agents idx (B, Na) (present (B, Na)) of rows (B,) in the packed arrays (pose (R, N, T, 3),
    vel (R, N, T, 2), valid (R, N, T), size (R, N, 2)) over the Th steps up to ``step`` (B,),
    in the frames ego_pose (B, 3)."""
    B, Na = idx.shape
    Th, T = history_steps, a_pose.shape[2]
    feats = np.empty((B, Na, Th, 8))
    mask = np.empty((B, Na, Th), np.bool_)
    for b in range(B):
        r = rows[b]
        ex, ey, eyaw = ego_pose[b, 0], ego_pose[b, 1], ego_pose[b, 2]
        c, s = math.cos(eyaw), math.sin(eyaw)
        for i in range(Na):
            n = idx[b, i]
            ln, wd = a_size[r, n, 0], a_size[r, n, 1]
            for k in range(Th):
                h = step[b] + k - (Th - 1)
                t = min(max(h, 0), T - 1)
                m = a_valid[r, n, t] and h >= 0 and present[b, i]
                mask[b, i, k] = m
                w = 1.0 if m else 0.0
                dx, dy = a_pose[r, n, t, 0] - ex, a_pose[r, n, t, 1] - ey
                dyaw = (a_pose[r, n, t, 2] - eyaw + math.pi) % (2.0 * math.pi) - math.pi
                vx0, vy0 = a_vel[r, n, t, 0], a_vel[r, n, t, 1]
                feats[b, i, k, 0] = (c * dx + s * dy) * w
                feats[b, i, k, 1] = (-s * dx + c * dy) * w
                feats[b, i, k, 2] = math.cos(dyaw) * w
                feats[b, i, k, 3] = math.sin(dyaw) * w
                feats[b, i, k, 4] = (c * vx0 + s * vy0) * w
                feats[b, i, k, 5] = (-s * vx0 + c * vy0) * w
                feats[b, i, k, 6] = ln * w
                feats[b, i, k, 7] = wd * w
    return feats, mask
