"""Oriented-box overlap by the separating-axis theorem, vectorised over any batch shape."""

from __future__ import annotations

import numpy as np


def boxes_overlap(ax, ay, ayaw, al, aw, bx, by, byaw, bl, bw) -> np.ndarray:
    """True where box A (centre, yaw, length, width) and box B overlap; inputs broadcast.

    Two rectangles are disjoint iff one of their four edge normals separates them.
    """
    ca, sa, cb, sb = np.cos(ayaw), np.sin(ayaw), np.cos(byaw), np.sin(byaw)
    dx, dy = bx - ax, by - ay
    hal, haw, hbl, hbw = al / 2, aw / 2, bl / 2, bw / 2
    sep = np.zeros(np.broadcast(ax, bx, ayaw, byaw).shape, dtype=bool)
    for ux, uy in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        ra = hal * np.abs(ca * ux + sa * uy) + haw * np.abs(-sa * ux + ca * uy)
        rb = hbl * np.abs(cb * ux + sb * uy) + hbw * np.abs(-sb * ux + cb * uy)
        sep |= np.abs(dx * ux + dy * uy) > ra + rb
    return ~sep


def ego_overlaps(x, y, yaw, length, width, valid, ego: int, margin_m: float) -> np.ndarray:
    """(N,) bool: which tracks touch the ego at any step where both are valid.

    Arrays are (N, T); boxes are grown by ``margin_m`` on every side.
    """
    n = x.shape[0]
    dx = x - x[ego]
    dy = y - y[ego]
    reach = 0.5 * (np.hypot(length, width) + np.hypot(length[ego], width[ego])) + 2 * margin_m
    near = valid & valid[ego] & (dx * dx + dy * dy < reach * reach)
    near[ego] = False
    hit = np.zeros(n, dtype=bool)
    if not near.any():
        return hit
    i, t = np.nonzero(near)
    m2 = 2 * margin_m
    ov = boxes_overlap(x[ego, t], y[ego, t], yaw[ego, t], length[ego, t] + m2, width[ego, t] + m2,
                       x[i, t], y[i, t], yaw[i, t], length[i, t] + m2, width[i, t] + m2)
    hit[i[ov]] = True
    return hit


def pair_overlaps(x, y, yaw, length, width, valid, rows: np.ndarray) -> list[tuple[int, int]]:
    """Pairs (i, j), i < j, among ``rows`` whose boxes overlap at some step where both are
    valid. Arrays are (N, T); a centre-distance prefilter keeps this cheap."""
    if rows.size < 2:
        return []
    ii, jj = np.triu_indices(rows.size, 1)
    a, b = rows[ii], rows[jj]
    reach = 0.5 * (np.hypot(length[a], width[a]) + np.hypot(length[b], width[b]))
    near = valid[a] & valid[b] & ((x[a] - x[b]) ** 2 + (y[a] - y[b]) ** 2 < reach * reach)
    p, t = np.nonzero(near)
    if p.size == 0:
        return []
    ia, ib = a[p], b[p]
    ov = boxes_overlap(x[ia, t], y[ia, t], yaw[ia, t], length[ia, t], width[ia, t],
                       x[ib, t], y[ib, t], yaw[ib, t], length[ib, t], width[ib, t])
    return sorted({(int(i), int(j)) for i, j in zip(ia[ov], ib[ov])})
