"""Test helpers for the synthetic source, written independently of the generator: an own
separating-axis overlap, point-to-polyline distance, kinematics from finite differences, and
the sample of clips the tests share (4 per family, seed 11, made once per process)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from rad2cli.data.sources.synthetic import SCENARIOS, generate_clip

SEED = 11
PER_FAMILY = 4


@lru_cache(maxsize=1)
def sample_clips() -> tuple:
    """Clips 0..31 of seed 11: four of each family."""
    return tuple(generate_clip(i, SEED) for i in range(PER_FAMILY * len(SCENARIOS)))


def by_family(clips, family):
    out = [c for c in clips if c.scenario == family]
    assert len(out) == PER_FAMILY
    return out


def sat_overlap(a, b):
    """a, b: (..., 5) arrays of (x, y, yaw, length, width). True where the boxes overlap."""
    def axes(p):
        c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
        return [(c, s), (-s, c)]

    def radius(p, ux, uy):
        c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
        return p[..., 3] / 2 * np.abs(c * ux + s * uy) + p[..., 4] / 2 * np.abs(-s * ux + c * uy)

    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    separated = np.zeros(dx.shape, bool)
    for ux, uy in axes(a) + axes(b):
        separated |= np.abs(dx * ux + dy * uy) > radius(a, ux, uy) + radius(b, ux, uy)
    return ~separated


def clip_boxes(clip, rows=slice(None)):
    return np.stack([clip.x[rows], clip.y[rows], clip.yaw[rows], clip.length[rows], clip.width[rows]], axis=-1)


def ego_hits(clip, ego_box):
    """Per agent: does ``ego_box`` (T, 5) overlap it at any step where the agent is valid?"""
    e = clip.ego_index
    agents = [i for i in range(clip.num_tracks) if i != e]
    ov = sat_overlap(ego_box[None], clip_boxes(clip, agents)) & clip.valid[agents]
    return ov.any(axis=1)


def point_polyline_distance(px, py, xs, ys):
    """Distance (P,) of points to a polyline, and the arc length (P,) of the nearest point."""
    ax, ay, bx, by = xs[:-1], ys[:-1], xs[1:], ys[1:]
    seg = np.hypot(bx - ax, by - ay)
    u = ((px[:, None] - ax) * (bx - ax) + (py[:, None] - ay) * (by - ay)) / np.maximum(seg**2, 1e-12)
    u = np.clip(u, 0, 1)
    qx, qy = ax + u * (bx - ax), ay + u * (by - ay)
    dist = np.hypot(px[:, None] - qx, py[:, None] - qy)
    j = dist.argmin(axis=1)
    along = np.concatenate([[0.0], np.cumsum(seg)])[j] + u[np.arange(px.size), j] * seg[j]
    return dist[np.arange(px.size), j], along


def speed(clip, i):
    return np.hypot(clip.vx[i], clip.vy[i])


def accel(clip, i):
    """Longitudinal acceleration (T,) from finite differences of speed; NaN next to invalid steps."""
    a = np.gradient(speed(clip, i), clip.dt)
    v = clip.valid[i]
    ok = v & np.concatenate([[True], v[:-1]]) & np.concatenate([v[1:], [True]])
    return np.where(ok, a, np.nan)


def start_lane(clip):
    """The lane-centre polyline the ego starts on."""
    e = clip.ego_index
    lanes = clip.map_of_kind("lane_center")
    d = [point_polyline_distance(clip.x[e, :1], clip.y[e, :1], m.xs, m.ys)[0][0] for m in lanes]
    return lanes[int(np.argmin(d))]


def lane_frame(clip, lane, i, t=slice(None)):
    """(lateral distance, arc length) of track i along a lane polyline at steps t."""
    return point_polyline_distance(np.atleast_1d(clip.x[i, t]), np.atleast_1d(clip.y[i, t]), lane.xs, lane.ys)


def constant_velocity_ego(clip):
    """Ego boxes (T, 5) of a naive planner holding the initial speed along the route."""
    e = clip.ego_index
    r = clip.route
    _, s0 = point_polyline_distance(clip.x[e, :1], clip.y[e, :1], r.xs, r.ys)
    seg = np.hypot(np.diff(r.xs), np.diff(r.ys))
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = s0[0] + speed(clip, e)[0] * clip.dt * np.arange(clip.num_steps)
    x, y = np.interp(s, cum, r.xs), np.interp(s, cum, r.ys)
    j = np.clip(np.searchsorted(cum, s) - 1, 0, seg.size - 1)
    yaw = np.arctan2(np.diff(r.ys), np.diff(r.xs))[j]
    return np.stack([x, y, yaw, clip.length[e], clip.width[e]], axis=-1)


