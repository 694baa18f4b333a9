"""A clip's static map prepared for rasterising (:func:`prepare_clip`), and the drawing style.

What does not depend on the step is done once per clip: the map polylines of each
occupancy channel flattened into one table of points, cut into chunks with bounding
circles so :class:`~rad2cli.sim.raster_draw.RasterJob` can skip the chunks beyond a view
before any transform.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rad2cli.sim.raster_canvas import ONE
from rad2cli.sim.scene import SceneBatch
from rad2cli.sim.types import BEVConfig


@dataclass(frozen=True)
class RasterStyle:
    """How map elements and agents are drawn (beyond the geometry in BEVConfig)."""

    line_width_px: int = 3
    """Thickness of lane centres, lane boundaries and road edges (px). Thinner lines lose
    their core to the blur of a sub-pixel bilinear warp."""
    route_width_px: int = 3
    """Thickness of the route polyline (px)."""
    lane_half_width_m: float = 1.9
    """Half width of the lane-centre buffer used as drivable area when a clip has no
    drivable polygons (m)."""
    min_agent_size_m: float = 1.5
    """Boxes are drawn at least this long and wide (m) so pedestrians (≈0.6 m, about a
    pixel) stay visible after warping (3 px)."""
    signal_half_width_m: float = 1.9
    """A red signal's stop line in the ``signal_stop`` channel reaches this far each side of
    its stop point, across the controlled lane (m): a lane's half width."""
    supersample: int = 4
    """Occupancy is drawn on a canvas this many times finer and box-filtered down, so
    pixels hold area coverage: a warped raster then matches one drawn at the warped pose
    (OpenCV's own anti-aliasing dilates shapes by about half a pixel). 1: hard 0/255."""


@dataclass
class _Layer:
    """Polylines (or polygons) of one channel, flattened: points (N, 2) world, and per
    point whether a segment starts there (its successor is in the same polyline)."""

    name: str
    fill: bool
    thick: int
    pts: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    seg: np.ndarray


def _layer(name: str, polys: list[np.ndarray], fill: bool, thick: int) -> _Layer | None:
    if not polys:
        return None
    pts = np.concatenate(polys).astype(np.float64)
    lens = np.array([len(p) for p in polys])
    ends = np.cumsum(lens)
    starts = ends - lens
    seg = np.ones(len(pts), bool)
    seg[ends - 1] = False  # the last point of a polyline starts no segment
    return _Layer(name, fill, thick, pts, starts, ends, seg)


def _clip_layers(scene: SceneBatch, s: int, channels: tuple[str, ...], cfg: BEVConfig, style: RasterStyle,
                 F: int) -> list[_Layer]:
    """A clip's static map as one flat layer per occupancy channel that draws it."""
    clip = scene.clips[s]

    def pl(kinds, min_pts):
        return [np.stack([m.xs, m.ys], -1).astype(np.float64) for m in clip.map
                if m.kind in kinds and len(m.xs) >= min_pts]

    drivable, centres = pl(("drivable_area",), 3), pl(("lane_center",), 2)
    layers = []
    if "drivable" in channels:
        if drivable:
            layers.append(_layer("drivable", drivable, True, 0))
        elif centres:
            lane_thick = max(int(round(2 * style.lane_half_width_m / cfg.resolution_m * F)), 1)
            layers.append(_layer("drivable", centres, False, lane_thick))
    route = [scene.route[s, : max(int(scene.route_len[s]), 1)]]
    for name, lst, thick in (("lane_center", centres, style.line_width_px),
                             ("lane_boundary", pl(("lane_boundary", "road_edge"), 2), style.line_width_px),
                             ("route", route, style.route_width_px)):
        if name in channels and lst:
            layers.append(_layer(name, lst, False, thick * F))
    return [lay for lay in layers if lay is not None]


_CHUNK = 8
"""Segments per chunk of a line (points per chunk of a polygon): the unit of the coarse
world-frame test against the view."""


@dataclass
class ClipMap:
    """A clip's static map prepared for drawing (:func:`prepare_clip`).

    layers: one per occupancy channel drawn from the map. Lines: all their points as rows
    (N, 4) of ``rec``: world x, y (m), the layer's culling margin (1/16 px) and
    ``2 * layer + (a segment starts at the point)``; cut into chunks of up to ``_CHUNK``
    segments, points lo..hi (K,) inclusive, each with a bounding circle, centre (K, 2) and
    radius (K,) (m); ``cont`` (K,): the next chunk continues the same line. Polygons (filled
    layers): their points ``fill`` (M, 4) in the same layout but for the point's polygon in
    place of the margin, per polygon (layer, first row, end row); cut into chunks of up to ``_CHUNK`` points, rows
    fill_lo..fill_hi (Kf,) inclusive, with bounding circles fill_centre (Kf, 2), fill_radius
    (Kf,) (m).
    """

    layers: list[_Layer]
    rec: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    cont: np.ndarray
    fill: np.ndarray
    fill_polys: list[tuple[int, int, int]]
    fill_lo: np.ndarray
    fill_hi: np.ndarray
    fill_centre: np.ndarray
    fill_radius: np.ndarray


def prepare_clip(scene: SceneBatch, scene_idx: int, cfg: BEVConfig = BEVConfig(),
                 style: RasterStyle = RasterStyle()) -> ClipMap:
    """The part of rasterising clip ``scene_idx`` that does not depend on the step: keep it
    and pass it to :func:`~rad2cli.sim.raster.rasterize_steps` (or
    :func:`~rad2cli.sim.raster.rasterize_samples`) when drawing a clip a few steps at a time."""
    F = max(int(style.supersample), 1)
    layers = _clip_layers(scene, int(scene_idx), tuple(cfg.channels), cfg, style, F)

    def rows(i, lay):  # a line's segment wholly beyond one canvas edge by more than the margin draws nothing
        return np.concatenate([lay.pts, np.full((len(lay.pts), 1), (lay.thick // 2 + 2) * ONE),
                               (2 * i + (lay.seg & (not lay.fill)))[:, None]], 1)

    lines, fills, lo, hi, fill_polys, flo, fhi = [], [], [], [], [], [], []
    n_line = n_fill = 0
    for i, lay in enumerate(layers):
        if lay.fill:
            for s0, s1 in zip((lay.starts + n_fill).tolist(), (lay.ends + n_fill).tolist()):
                fill_polys.append((i, s0, s1))
                c0 = np.arange(s0, s1, _CHUNK)
                flo.append(c0)
                fhi.append(np.minimum(c0 + _CHUNK, s1) - 1)
            fills.append(rows(i, lay))
            n_fill += len(lay.pts)
            continue
        for s0, s1 in zip((lay.starts + n_line).tolist(), (lay.ends + n_line).tolist()):
            c0 = np.arange(s0, s1 - 1, _CHUNK)  # segments s0 .. s1 - 2, _CHUNK at a time
            lo.append(c0)
            hi.append(np.minimum(c0 + _CHUNK, s1 - 1))
        lines.append(rows(i, lay))
        n_line += len(lay.pts)

    def cat(parts):
        return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)

    def circles(pts, lo, hi):
        """A circle around each chunk's points: about the middle of its first and last, of
        half its length as a path (no point of the path is farther from that middle)."""
        if not len(lo):
            return np.zeros((0, 2)), np.zeros(0)
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts[:, :2], axis=0).T))])
        return 0.5 * (pts[lo, :2] + pts[hi, :2]), 0.5 * (arc[hi] - arc[lo]) + 1e-6

    rec = np.concatenate(lines) if lines else np.zeros((0, 4))
    fill = np.concatenate(fills) if fills else np.zeros((0, 4))
    lo, hi, flo, fhi = cat(lo), cat(hi), cat(flo), cat(fhi)
    for g, (_, s0, s1) in enumerate(fill_polys):
        fill[s0:s1, 2] = g
    return ClipMap(layers, rec, lo, hi, *circles(rec, lo, hi),
                   np.append(lo[1:] == hi[:-1], False) if len(lo) else np.zeros(0, bool),
                   fill, fill_polys, flo, fhi, *circles(fill, flo, fhi))
