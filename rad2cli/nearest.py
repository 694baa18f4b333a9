"""Compiled nearest-point searches over packed scene geometry (numba).

Every observation asks, per environment, how far each of its clip's map pieces (E
pieces × P points) lies from the ego, and every projection onto a route starts from the
route vertex (of R) nearest the point. numpy builds these as (B, E, P, 2) or (B, Q, R)
temporaries and reads them several times (the map distances alone took 4.6 ms at B = 64,
E = 359, P = 10 on a 2 GHz EPYC); a compiled loop reads each point once, straight from
the packed arrays (no gather of the batch's rows).

The arithmetic is the numpy code's, in the same order and in float64, and ties go to the
first index as with ``np.argmin``: for finite coordinates the results are identical, not
just close (``tests/test_nearest.py`` checks them against the numpy expressions). A NaN
point is skipped here, where numpy's minimum would have propagated it.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _piece_distances(pts, mask, scene_idx, xy, max_dist):
    B, E, P = len(scene_idx), pts.shape[1], pts.shape[2]
    out = np.empty((B, E))
    for b in range(B):
        s, x, y = scene_idx[b], xy[b, 0], xy[b, 1]
        for e in range(E):
            best = np.inf
            for p in range(P):
                dx = pts[s, e, p, 0] - x
                dy = pts[s, e, p, 1] - y
                d2 = dx * dx + dy * dy
                if d2 < best:
                    best = d2
            d = math.sqrt(best)
            out[b, e] = d if (mask[s, e] and d <= max_dist) else np.inf
    return out


def piece_distances(pts: np.ndarray, mask: np.ndarray, scene_idx: np.ndarray, xy: np.ndarray,
                    max_dist: float) -> np.ndarray:
    """Distance (B, E) m from world points xy (B, 2) to the nearest point of each piece of
    packed polylines pts (S, E, P, 2) of scenes scene_idx (B,); inf where the piece is
    masked out (mask (S, E) False) or farther than ``max_dist``."""
    return _piece_distances(np.ascontiguousarray(pts, np.float64), np.ascontiguousarray(mask, np.bool_),
                            np.ascontiguousarray(scene_idx, np.int64), np.ascontiguousarray(xy, np.float64),
                            float(max_dist))


@_jit
def _nearest_vertex(points, lines, n):
    B, Q = points.shape[0], points.shape[1]
    out = np.zeros((B, Q), np.int64)
    for b in range(B):
        for q in range(Q):
            x, y = points[b, q, 0], points[b, q, 1]
            best, arg = np.inf, 0
            for r in range(n[b]):
                dx = x - lines[b, r, 0]
                dy = y - lines[b, r, 1]
                d2 = dx * dx + dy * dy
                if d2 < best:
                    best, arg = d2, r
            out[b, q] = arg
    return out


def nearest_vertex(points: np.ndarray, lines: np.ndarray, n: np.ndarray | None = None) -> np.ndarray:
    """Index (B, Q) of the vertex of polyline b (lines (B, R, 2)) nearest each point
    (points (B, Q, 2)), among its first ``n[b]`` vertices (all R by default; at least
    one is searched); the first on ties. NaN points get vertex 0."""
    lines = np.ascontiguousarray(lines, np.float64)
    B, R = lines.shape[:2]
    n = np.full(B, R, np.int64) if n is None else np.clip(np.asarray(n, np.int64), 1, R)
    return _nearest_vertex(np.ascontiguousarray(points, np.float64), lines, np.ascontiguousarray(n))
