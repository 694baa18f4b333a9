"""Clips packed into dense, padded arrays that the batched simulator indexes.

S clips, N agent tracks (ego excluded, padded), T steps (padded to the longest clip),
E static map elements cut into pieces of at most ``piece_length_m`` and resampled to P
points, R route points at ``route_spacing_m``, the traffic signals
(:class:`~rad2cli.sim.signals.SceneSignals`, K per clip). World frame, float64.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from rad2cli.data.clip import Clip
from rad2cli.geometry import polyline_arclength, project_to_polylines, resample_polyline, wrap_angle
from rad2cli.sim.signals import SceneSignals, pack_signals
from rad2cli.sim.types import AGENT_KINDS, MAP_TOKEN_KINDS


@dataclass(frozen=True)
class SceneConfig:
    """How clips are packed."""

    map_points: int = 10
    """Points per packed map piece."""
    piece_length_m: float = 20.0
    """Long map polylines are cut into pieces of at most this length (m)."""
    route_spacing_m: float = 0.5
    """Arc-length spacing of the packed route (m)."""
    drivable_resolution_m: float = 0.25
    """World-frame drivable-area raster resolution (m/px) for the off-road check."""
    lane_half_width_m: float = 1.9
    """Half width used to buffer lane centres where a clip has no drivable polygons (m)."""
    drivable_margin_m: float = 60.0
    """Raster margin around the map's extent (m)."""


@dataclass
class SceneBatch:
    """S clips packed for the simulator (see module docstring for S, N, T, E, P, R)."""

    clips: tuple[Clip, ...]
    dt: float
    num_steps: np.ndarray  # (S,) int
    ego_log: np.ndarray  # (S, T, 3) logged ego pose x, y, yaw
    ego_speed_log: np.ndarray  # (S, T) logged ego speed (m/s)
    ego_valid: np.ndarray  # (S, T) bool
    ego_size: np.ndarray  # (S, 2) length, width (m)
    agent_pose: np.ndarray  # (S, N, T, 3)
    agent_vel: np.ndarray  # (S, N, T, 2) world-frame vx, vy
    agent_size: np.ndarray  # (S, N, 2) length, width
    agent_valid: np.ndarray  # (S, N, T) bool (False for padding)
    agent_kind: np.ndarray  # (S, N) int64 into AGENT_KINDS
    map_pts: np.ndarray  # (S, E, P, 2)
    map_kind: np.ndarray  # (S, E) int64 into MAP_TOKEN_KINDS
    map_mask: np.ndarray  # (S, E) bool
    route: np.ndarray  # (S, R, 2), padded by repeating the last point
    route_s: np.ndarray  # (S, R) arc length (m)
    route_len: np.ndarray  # (S,) number of real route points
    config: "SceneConfig" = field(default_factory=lambda: SceneConfig())
    _drivable: dict = field(default_factory=dict, repr=False)
    signals: SceneSignals | None = None
    """The clips' traffic signals (K = 0 when none has one)."""

    @property
    def num_clips(self) -> int:
        return len(self.clips)

    @property
    def clip_ids(self) -> tuple[str, ...]:
        return tuple(c.clip_id for c in self.clips)

    def route_projection(self, scene_idx: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points xy (B, 2), or (B, Q, 2) for Q points per scene, onto the
        routes of scenes scene_idx (B,).

        Returns arc length along the route (B,) or (B, Q) m and signed lateral offset (left
        positive), on the segments around the nearest route point. Each point's answer does
        not depend on the others projected with it (one call for several is exact).
        """
        scene_idx = np.asarray(scene_idx, np.int64)
        xy = np.asarray(xy)
        arc, lat = project_to_polylines(xy if xy.ndim == 3 else xy[:, None, :], self.route[scene_idx], window=3,
                                        arc_length=self.route_s[scene_idx])
        return (arc, lat) if xy.ndim == 3 else (arc[:, 0], lat[:, 0])

    def route_points(self, scene_idx: np.ndarray, arc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Route positions (B, Q, 2) and headings (B, Q) at arc lengths arc (B, Q) (clamped)."""
        scene_idx = np.asarray(scene_idx, np.int64)
        B, Q = arc.shape
        rs = self.route_s[scene_idx]  # (B, R)
        route = self.route[scene_idx]
        R = rs.shape[1]
        big = (rs[:, -1].max() + arc.max() + 10.0) if R else 1.0
        off = np.arange(B)[:, None] * (2 * big + 10.0)
        flat = (rs + off).ravel()
        q = np.clip(arc, 0.0, rs[:, -1:]) + off
        j = np.clip(np.searchsorted(flat, q.ravel(), side="right").reshape(B, Q) - 1 - np.arange(B)[:, None] * R, 0, R - 2)
        b = np.arange(B)[:, None]
        s_a, s_b = rs[b, j], rs[b, j + 1]
        w = np.where(s_b - s_a > 1e-9, (np.clip(arc, 0.0, rs[:, -1:]) - s_a) / np.maximum(s_b - s_a, 1e-9), 0.0)
        pa, pb = route[b, j], route[b, j + 1]
        pts = pa + w[..., None] * (pb - pa)
        d = pb - pa
        # a padded (repeated) tail has zero-length segments: fall back on the last real one
        last = np.maximum(self.route_len[scene_idx] - 2, 0)
        dl = route[np.arange(B), last + 1] - route[np.arange(B), last]
        zero = (np.abs(d).sum(-1) < 1e-12)
        d = np.where(zero[..., None], dl[:, None, :], d)
        # extrapolate straight beyond the route's end
        beyond = np.maximum(arc - rs[:, -1:], 0.0)
        u = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
        pts = pts + beyond[..., None] * u
        return pts, np.arctan2(d[..., 1], d[..., 0])

    def drivable(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """World drivable raster of clip s: (Hd, Wd) uint8 (row = y, col = x) and the world
        (x, y) of pixel (0, 0), built afresh (lookups use the packed copy of
        :meth:`on_drivable`)."""
        return drivable_raster(self.clips[int(s)], self.config)

    def _drivable_flat(self):
        """All clips' drivable rasters as one flat bit buffer (built once, on the first
        query), so a batch of points from many clips is looked up without a per-clip loop.
        Packed 8 pixels to a byte: at 0.25 m a clip's raster is a few MB as bytes, and 800
        clips held 2.5 GB twice over (the grids and their concatenation)."""
        if "flat" not in self._drivable:
            packed, shapes, origins = [], [], []
            for k in range(self.num_clips):
                g, o = self.drivable(k)
                packed.append(np.packbits(g.ravel() > 0))
                shapes.append(g.shape)
                origins.append(o)
            shapes = np.array(shapes, np.int64)  # (S, 2) rows, cols
            starts = np.concatenate([[0], np.cumsum([len(p) for p in packed])[:-1]]) * 8  # bit offset of each clip
            self._drivable["flat"] = (np.concatenate(packed), starts.astype(np.int64), shapes, np.stack(origins))
        return self._drivable["flat"]

    def on_drivable(self, scene_idx: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Whether world points xy (B, 2) of scenes scene_idx (B,) lie on the drivable area."""
        scene_idx = np.asarray(scene_idx, np.int64)
        bits, starts, shapes, origins = self._drivable_flat()
        px = np.floor((np.asarray(xy, np.float64) - origins[scene_idx]) / self.config.drivable_resolution_m)
        px = px.astype(np.int64)
        c, r = px[:, 0], px[:, 1]
        rows, cols = shapes[scene_idx, 0], shapes[scene_idx, 1]
        inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        out = np.zeros(len(scene_idx), dtype=bool)
        bit = starts[scene_idx[inside]] + r[inside] * cols[inside] + c[inside]
        out[inside] = (bits[bit >> 3] >> (7 - (bit & 7))) & 1 > 0
        return out

    def paths_on_drivable(self, scene_idx: np.ndarray, ego_xy: np.ndarray, paths: np.ndarray) -> np.ndarray:
        """(P, M) whether each of M world paths (P, M, H, 2) of scenes ``scene_idx`` (P,)
        stays on the drivable area at every point; all True where the ego (at ``ego_xy``
        (P, 2)) is already off it, so a veto never rules out every candidate at once."""
        s = np.asarray(scene_idx, np.int64)
        P, M, H, _ = paths.shape
        on = self.on_drivable(np.repeat(s, M * H), np.asarray(paths).reshape(-1, 2)).reshape(P, M, H)
        return on.all(2) | ~self.on_drivable(s, ego_xy)[:, None]


def _pieces(xs: np.ndarray, ys: np.ndarray, piece_m: float, points: int) -> list[np.ndarray]:
    pts = np.stack([xs, ys], -1).astype(np.float64)
    if len(pts) < 2:
        return [np.repeat(pts[:1], points, 0)] if len(pts) else []
    s = polyline_arclength(pts)
    n = max(int(np.ceil(s[-1] / piece_m)), 1)
    edges = np.linspace(0.0, s[-1], n + 1)
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        q = np.linspace(a, b, points)
        out.append(np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], -1))
    return out


def drivable_raster(clip: Clip, cfg: SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """World-frame drivable mask of a clip: (Hd, Wd) uint8 and the world (x, y) of pixel (0, 0).

    Uses the clip's ``drivable_area`` polygons; without any, lane centres buffered by
    ``lane_half_width_m``. The ego's own logged path is always drivable, so a log replay
    is never off-road because of a map gap.
    """
    ego = clip.ego_index
    v = clip.valid[ego]
    xs = [clip.x[ego][v]]
    ys = [clip.y[ego][v]]
    for m in clip.map:
        xs.append(m.xs)
        ys.append(m.ys)
    allx, ally = np.concatenate(xs), np.concatenate(ys)
    res = cfg.drivable_resolution_m
    origin = np.array([allx.min() - cfg.drivable_margin_m, ally.min() - cfg.drivable_margin_m])
    w = int(np.ceil((allx.max() + cfg.drivable_margin_m - origin[0]) / res)) + 1
    h = int(np.ceil((ally.max() + cfg.drivable_margin_m - origin[1]) / res)) + 1
    grid = np.zeros((h, w), dtype=np.uint8)

    def px(xs_, ys_):
        return np.round(np.stack([(xs_ - origin[0]) / res, (ys_ - origin[1]) / res], -1) * 4).astype(np.int32)

    polys = clip.map_of_kind("drivable_area")
    if polys:
        cv2.fillPoly(grid, [px(p.xs, p.ys) for p in polys if len(p.xs) >= 3], 1, lineType=cv2.LINE_8, shift=2)
    else:
        thick = max(int(round(2 * cfg.lane_half_width_m / res)), 1)
        lanes = [px(p.xs, p.ys) for p in clip.map_of_kind("lane_center") if len(p.xs) >= 2]
        if lanes:
            cv2.polylines(grid, lanes, False, 1, thickness=thick, lineType=cv2.LINE_8, shift=2)
    ego_path = px(clip.x[ego][v], clip.y[ego][v])
    if len(ego_path) >= 2:
        cv2.polylines(grid, [ego_path], False, 1, thickness=max(int(round(2.0 / res)), 1), shift=2)
    return grid, origin


def pack_scenes(clips: list[Clip] | tuple[Clip, ...], cfg: SceneConfig = SceneConfig()) -> SceneBatch:
    """Pack clips (all at the same dt) into a :class:`SceneBatch`."""
    clips = tuple(clips)
    if not clips:
        raise ValueError("no clips to pack")
    dts = {round(c.dt, 6) for c in clips}
    if len(dts) != 1:
        raise ValueError(f"clips have different dt: {sorted(dts)}")
    map_idx = {k: i for i, k in enumerate(MAP_TOKEN_KINDS)}
    map_pts, map_kind, map_mask = _pack_map([_map_pieces(c, cfg, map_idx) for c in clips], cfg.map_points)
    route, route_s, route_len = _pack_routes([_route_points(c, cfg.route_spacing_m) for c in clips])
    tracks = _pack_tracks(clips)
    return SceneBatch(
        clips=clips, dt=float(clips[0].dt), num_steps=np.array([c.num_steps for c in clips]),
        **tracks, map_pts=map_pts, map_kind=map_kind, map_mask=map_mask,
        route=route, route_s=route_s, route_len=route_len, config=cfg,
        signals=pack_signals(clips, route, route_s, tracks["ego_log"].shape[1]),
    )


def _pack_tracks(clips: tuple[Clip, ...]) -> dict[str, np.ndarray]:
    """The ego's and the other agents' tracks of every clip, padded to (S, N, T): the
    :class:`SceneBatch` fields ``ego_*`` and ``agent_*``."""
    S = len(clips)
    T = max(c.num_steps for c in clips)
    N = max(max(c.num_tracks - 1, 1) for c in clips)
    kind_idx = {k: i for i, k in enumerate(AGENT_KINDS)}
    ego_log = np.zeros((S, T, 3))
    ego_speed = np.zeros((S, T))
    ego_valid = np.zeros((S, T), bool)
    ego_size = np.zeros((S, 2))
    agent_pose = np.zeros((S, N, T, 3))
    agent_vel = np.zeros((S, N, T, 2))
    agent_size = np.ones((S, N, 2))
    agent_valid = np.zeros((S, N, T), bool)
    agent_kind = np.zeros((S, N), np.int64)
    for s, c in enumerate(clips):
        e = c.ego_index
        n = c.num_steps
        ego_log[s, :n] = np.stack([c.x[e], c.y[e], c.yaw[e]], -1)
        ego_log[s, n:] = ego_log[s, n - 1]
        ego_speed[s, :n] = np.hypot(c.vx[e], c.vy[e])
        ego_valid[s, :n] = c.valid[e]
        ev = c.valid[e]
        ego_size[s] = [np.median(c.length[e][ev]), np.median(c.width[e][ev])] if ev.any() else [4.5, 2.0]
        others = np.array([i for i in range(c.num_tracks) if i != e], dtype=np.int64)
        k = len(others)
        if k:
            agent_pose[s, :k, :n] = np.stack([c.x[others], c.y[others], c.yaw[others]], -1)
            agent_vel[s, :k, :n] = np.stack([c.vx[others], c.vy[others]], -1)
            agent_valid[s, :k, :n] = c.valid[others]
            for j, i in enumerate(others):
                vi = c.valid[i]
                if vi.any():
                    agent_size[s, j] = [np.median(c.length[i][vi]), np.median(c.width[i][vi])]
                agent_kind[s, j] = kind_idx.get(str(c.kinds[i]), kind_idx["static"])
    return dict(ego_log=ego_log, ego_speed_log=ego_speed, ego_valid=ego_valid, ego_size=ego_size,
                agent_pose=agent_pose, agent_vel=agent_vel, agent_size=agent_size, agent_valid=agent_valid,
                agent_kind=agent_kind)


def _map_pieces(c: Clip, cfg: SceneConfig, map_idx: dict[str, int]) -> list[tuple[np.ndarray, int]]:
    """A clip's map elements of the token kinds, cut into pieces: (points (P, 2), kind index)."""
    pcs = []
    for m in c.map:
        if m.kind in map_idx:
            for p in _pieces(m.xs, m.ys, cfg.piece_length_m, cfg.map_points):
                pcs.append((p, map_idx[m.kind]))
    return pcs


def _route_points(c: Clip, spacing_m: float) -> np.ndarray:
    """A clip's route resampled at ``spacing_m`` (the ego's valid logged path when it has none)."""
    e = c.ego_index
    r = c.route
    if r is None or len(r.xs) < 2:
        v = c.valid[e]
        rpts = np.stack([c.x[e][v], c.y[e][v]], -1)
    else:
        rpts = np.stack([r.xs, r.ys], -1)
    return resample_polyline(rpts, spacing=spacing_m)


def _pack_map(pieces_all: list[list[tuple[np.ndarray, int]]], points: int):
    """Map pieces of every clip padded to (S, E): points (S, E, P, 2), kinds (S, E), mask (S, E)."""
    S = len(pieces_all)
    E = max(max(len(p) for p in pieces_all), 1)
    map_pts = np.zeros((S, E, points, 2))
    map_kind = np.zeros((S, E), np.int64)
    map_mask = np.zeros((S, E), bool)
    for s, pcs in enumerate(pieces_all):
        if pcs:
            map_pts[s, : len(pcs)] = np.stack([p for p, _ in pcs])
            map_kind[s, : len(pcs)] = [k for _, k in pcs]
            map_mask[s, : len(pcs)] = True
    return map_pts, map_kind, map_mask


def _pack_routes(routes: list[np.ndarray]):
    """Routes padded to (S, R) by repeating the last point: points (S, R, 2), arc length
    (S, R) and number of real points (S,)."""
    S = len(routes)
    R = max(len(r) for r in routes)
    route = np.zeros((S, R, 2))
    route_s = np.zeros((S, R))
    route_len = np.zeros(S, np.int64)
    for s, r in enumerate(routes):
        route[s, : len(r)] = r
        route[s, len(r):] = r[-1]
        rs = polyline_arclength(r)
        route_s[s, : len(r)] = rs
        route_s[s, len(r):] = rs[-1]
        route_len[s] = len(r)
    return route, route_s, route_len


def ego_motion_from_log(scene: SceneBatch, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(B, 3) logged speed, acceleration and yaw rate at steps t (finite differences)."""
    T = scene.num_steps[s]
    t0 = np.where(t > 0, t - 1, t)
    t1 = np.where(t > 0, t, np.minimum(t + 1, T - 1))
    dt = scene.dt * np.maximum(t1 - t0, 1)
    v = scene.ego_speed_log[s, t]
    acc = (scene.ego_speed_log[s, t1] - scene.ego_speed_log[s, t0]) / dt
    yr = wrap_angle(scene.ego_log[s, t1, 2] - scene.ego_log[s, t0, 2]) / dt
    return np.stack([v, acc, yr], -1)
