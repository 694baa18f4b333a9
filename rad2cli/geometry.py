"""SE(2) poses, oriented boxes and polylines (numpy, batched over leading dims).

A pose is ``(..., 3)``: x (m), y (m), yaw (rad). Points are ``(..., 2)``.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def se2_matrix(pose: np.ndarray) -> np.ndarray:
    """(..., 3) pose -> (..., 3, 3) homogeneous matrix mapping local to world."""
    pose = np.asarray(pose, dtype=np.float64)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    m = np.zeros(pose.shape[:-1] + (3, 3))
    m[..., 0, 0], m[..., 0, 1], m[..., 0, 2] = c, -s, pose[..., 0]
    m[..., 1, 0], m[..., 1, 1], m[..., 1, 2] = s, c, pose[..., 1]
    m[..., 2, 2] = 1.0
    return m


def relative_pose(frame: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Pose ``pose`` expressed in the frame of ``frame`` (both (..., 3) world): frame⁻¹ · pose."""
    frame = np.asarray(frame, dtype=np.float64)
    pose = np.asarray(pose, dtype=np.float64)
    c, s = np.cos(frame[..., 2]), np.sin(frame[..., 2])
    dx, dy = pose[..., 0] - frame[..., 0], pose[..., 1] - frame[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(pose[..., 2] - frame[..., 2])], -1)


def compose(frame: np.ndarray, local: np.ndarray) -> np.ndarray:
    """World pose of ``local`` given in ``frame``: frame · local."""
    frame = np.asarray(frame, dtype=np.float64)
    local = np.asarray(local, dtype=np.float64)
    c, s = np.cos(frame[..., 2]), np.sin(frame[..., 2])
    x = frame[..., 0] + c * local[..., 0] - s * local[..., 1]
    y = frame[..., 1] + s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y, wrap_angle(frame[..., 2] + local[..., 2])], -1)


def to_local(points: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """World points (..., P, 2) -> coordinates in ``frame`` (..., 3), broadcast over P."""
    frame = np.asarray(frame, dtype=np.float64)[..., None, :]
    c, s = np.cos(frame[..., 2]), np.sin(frame[..., 2])
    dx, dy = points[..., 0] - frame[..., 0], points[..., 1] - frame[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy], -1)


def to_world(points: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Points (..., P, 2) in ``frame`` (..., 3) -> world coordinates."""
    frame = np.asarray(frame, dtype=np.float64)[..., None, :]
    c, s = np.cos(frame[..., 2]), np.sin(frame[..., 2])
    x, y = points[..., 0], points[..., 1]
    return np.stack([frame[..., 0] + c * x - s * y, frame[..., 1] + s * x + c * y], -1)


def box_corners(x, y, yaw, length, width) -> np.ndarray:
    """Oriented box corners, counter-clockwise from front-left: (...) -> (..., 4, 2)."""
    x, y, yaw, length, width = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (x, y, yaw, length, width)))
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = 0.5 * length, 0.5 * width
    lx = np.stack([hl, -hl, -hl, hl], -1)
    ly = np.stack([hw, hw, -hw, -hw], -1)
    cx = x[..., None] + c[..., None] * lx - s[..., None] * ly
    cy = y[..., None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([cx, cy], -1)


def polyline_arclength(pts: np.ndarray) -> np.ndarray:
    """(P, 2) polyline -> (P,) cumulative arc length from the first point (m)."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=-1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_polyline(pts: np.ndarray, num: int | None = None, spacing: float | None = None) -> np.ndarray:
    """Resample a (P, 2) polyline evenly by arc length to ``num`` points or at ``spacing`` metres."""
    pts = np.asarray(pts, dtype=np.float64)
    if len(pts) < 2:
        return np.repeat(pts[:1], num or 1, axis=0)
    s = polyline_arclength(pts)
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    pts, s = pts[keep], s[keep]
    if len(pts) < 2:
        return np.repeat(pts[:1], num or 1, axis=0)
    if num is None:
        num = max(int(np.floor(s[-1] / spacing)) + 1, 2)
    q = np.linspace(0.0, s[-1], num)
    return np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], -1)


def project_to_polylines(points: np.ndarray, lines: np.ndarray, window: int | None = None,
                         arc_length: np.ndarray | None = None):
    """Project points (B, Q, 2) onto polylines (B, R, 2), one polyline per batch row.

    Returns (arc length along the polyline (B, Q) m, signed lateral offset (B, Q) m, left
    of the direction of travel positive). Padding a polyline by repeating its last point
    is fine (zero-length segments never win). ``window=None`` checks every segment;
    ``window=w`` only the w segments on each side of the nearest vertex (same answer
    unless the polyline doubles back within that distance; much faster for long lines:
    the vertex search is a compiled loop (``rad2cli.nearest``), and only the
    2w candidate segments are gathered). ``arc_length`` (B, R): the lines' cumulative arc
    length at each vertex (``polyline_arclength``) when the caller has it (a packed
    route's ``route_s``); computed here otherwise (windowed mode only uses it).
    """
    points = np.asarray(points, dtype=np.float64)
    lines = np.asarray(lines, dtype=np.float64)
    B, R = lines.shape[:2]
    b = np.arange(B)[:, None, None]
    if window is None:
        seg = lines[:, 1:] - lines[:, :-1]  # (B, R-1, 2)
        seg_len = np.sqrt((seg**2).sum(-1))
        s0 = np.concatenate([np.zeros((B, 1)), np.cumsum(seg_len, 1)], 1)[:, :-1]  # (B, R-1)
        j = np.broadcast_to(np.arange(R - 1), points.shape[:2] + (R - 1,))  # (B, Q, S)
        a, ab, L = lines[b, j], seg[b, j], seg_len[b, j]  # (B, Q, S, 2), (B, Q, S)
        s_j = s0[b, j]
    else:
        from rad2cli.nearest import nearest_vertex  # numba: loaded only for windowed projections

        lx, ly = lines[..., 0], lines[..., 1]  # (B, R)
        near = nearest_vertex(points, lines)  # (B, Q)
        j = np.clip(near[..., None] + np.arange(-window, window)[None, None], 0, R - 2)  # (B, Q, 2w)
        a = lines[b, j]
        ab = lines[b, j + 1] - a  # (B, Q, 2w, 2)
        L = np.sqrt((ab**2).sum(-1))
        if arc_length is None:
            ex, ey = np.diff(lx, axis=1), np.diff(ly, axis=1)
            ex *= ex
            ey *= ey
            ex += ey
            arc_length = np.zeros((B, R))
            np.cumsum(np.sqrt(ex, out=ex), 1, out=arc_length[:, 1:])
        s_j = np.asarray(arc_length, dtype=np.float64)[b, j]
    ap = points[:, :, None, :] - a
    L2 = np.maximum(L**2, 1e-12)
    t = np.clip((ap * ab).sum(-1) / L2, 0.0, 1.0)
    d2 = ((ap - t[..., None] * ab) ** 2).sum(-1)
    k = np.argmin(d2, -1)[..., None]  # (B, Q, 1)
    pick = lambda x: np.take_along_axis(x, k, -1)[..., 0]  # noqa: E731
    arc = pick(s_j + t * L)
    cross = pick(ab[..., 0] * ap[..., 1] - ab[..., 1] * ap[..., 0])
    return arc, np.where(cross < 0, -1.0, 1.0) * np.sqrt(pick(d2))
