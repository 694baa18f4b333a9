"""The semantic BEV raster of a clip step: map, route and agents drawn around a pose.

Raster geometry is :class:`~rad2cli.sim.types.BEVConfig`: pixel (row r, col c) is at
ego-frame x = (ego_row_px - r) * res, y = (ego_col_px - c) * res (up is forward, left
is +y). Integer pixel coordinates are pixel *centres* (OpenCV's convention), so drawing
and :func:`rad2cli.sim.warp.warp` agree to sub-pixel accuracy. Values are the uint8
storage of :mod:`rad2cli.sim.bev_codec`:

- occupancy: 0..255 area coverage, drawn on a canvas ``supersample`` times finer and
  box-filtered (:class:`RasterStyle`). Vehicles are kinds vehicle and static;
  pedestrians and cyclists share a channel; lane boundaries include road edges;
  crosswalks are not drawn.
- velocity: painted with hard edges inside each agent's box, so the value is exact there.

How it is fast (same pixels as drawing every polyline of the clip and box-filtering the
whole canvas, which it replaced; ``tests/sim/test_bev.py`` and ``tests/sim/test_raster.py``
compare them):

- :func:`rasterize_samples` draws samples of any clips in one call (one fine canvas, the
  coordinate maths of all samples done at once), so a training batch of one step from
  each of 64 clips costs about what 64 steps of one clip do;
- lines are cut into chunks of 8 segments with bounding circles, and chunks beyond the
  view (by more than any line's half width) are skipped before any transform; of the
  rest, segments wholly beyond one edge of the canvas (by more than the line's half
  width) are dropped, since OpenCV draws a thick polyline as the union of per-segment
  quads and per-vertex discs;
- polygons (drivable area) lose the vertices whose two edges both lie above the canvas
  (or both below), which change no pixel of OpenCV's scanline fill
  (:func:`_fill_vertices`): most of a map-sized polygon, and OpenCV's walk over the rows
  up to them;
- the fine canvas is drawn with value 64 and halved by 2×2 ``INTER_AREA`` steps (OpenCV's
  vectorised case; a 4×4 area filter is ~7× slower): the averages stay exact integers,
  and one exact scaling maps them to the coverage code ``round(255 · n / F²)``;
- one fine canvas is drawn, filtered and cleared a channel at a time (it stays in the
  cache), over only the rows the channel drew on; agents' velocities are drawn as one
  agent-index image and looked up per channel;
- samples of a call can be split across the shared thread pool (``threads``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from rad2cli.geometry import box_corners
from rad2cli.sim.bev_codec import OCCUPANCY_CHANNELS, VEL_SCALE, VEL_ZERO, VELOCITY_CHANNELS, _channel_index
from rad2cli.sim.parallel import parallel_range
from rad2cli.sim.scene import SceneBatch
from rad2cli.sim.types import AGENT_KINDS, BEV_CHANNELS, BEVConfig

_SHIFT = 4  # fixed-point bits of OpenCV drawing coordinates (1/16 px)
_ONE = 1 << _SHIFT
_VEHICLE_KINDS = (AGENT_KINDS.index("vehicle"), AGENT_KINDS.index("static"))
_VRU_KINDS = (AGENT_KINDS.index("pedestrian"), AGENT_KINDS.index("cyclist"))
_FINE_VALUE = 64
"""Value drawn on the fine canvas when it is reduced by exact 2×2 halvings."""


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


def _view_radius(cfg: BEVConfig) -> float:
    """Distance (m) from the ego to the farthest view corner, plus a margin."""
    h, w = cfg.height_px, cfg.width_px
    rows = max(cfg.ego_row_px, h - cfg.ego_row_px)
    cols = max(cfg.ego_col_px, w - cfg.ego_col_px)
    return math.hypot(rows, cols) * cfg.resolution_m + 10.0


def _reduction(F: int) -> tuple[int, int]:
    """(value drawn on the fine canvas, number of exact 2×2 halvings that reduce it; 0: one
    INTER_AREA resize of a 255 canvas). For F = 2^j (j ≤ 3) the canvas holds 64 where drawn:
    each halving averages four multiples of 4^i exactly, so the result is 64·n/F² for n
    covered fine pixels, and ``v · 255/64`` (exact in binary, rounded to nearest) is the
    coverage code ``round(255 n / F²)`` a single INTER_AREA of a 255 canvas gives."""
    j = F.bit_length() - 1
    if F > 1 and F == 1 << j and j <= 3:
        return _FINE_VALUE, j
    return 255, 0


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
    and pass it to :func:`rasterize_steps` (or :func:`rasterize_samples`) when drawing a
    clip a few steps at a time."""
    F = max(int(style.supersample), 1)
    layers = _clip_layers(scene, int(scene_idx), tuple(cfg.channels), cfg, style, F)

    def rows(i, lay):  # a line's segment wholly beyond one canvas edge by more than the margin draws nothing
        return np.concatenate([lay.pts, np.full((len(lay.pts), 1), (lay.thick // 2 + 2) * _ONE),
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


def _fill_vertices(y: np.ndarray, prev: np.ndarray, nxt: np.ndarray, height: int) -> np.ndarray:
    """Which vertices of polygons can change a pixel when OpenCV fills them on a canvas
    ``height`` rows tall: (M,) bool, from the vertices' fixed-point (1/16 px) rows y (M,) and
    each one's predecessor and successor in its polygon (M,) (indices into y).

    OpenCV fills polygons scanline by scanline from the edges crossing each row, and draws
    every edge as a line: an edge whose ends both round to rows above the canvas (or both
    below) changes no pixel. A vertex whose two edges are both such is dropped; its
    neighbours, on the same side, are then joined by an edge that is such too. Most of a
    map-sized polygon's vertices go, and OpenCV no longer walks the rows up to them.
    """
    row = (y + (_ONE >> 1)) >> _SHIFT  # OpenCV's rounding of vertices to rows
    side = (row < 0).view(np.int8) + 2 * (row >= height).view(np.int8)
    return (side == 0) | (side[prev] != side) | (side[nxt] != side)


def rasterize_steps(scene: SceneBatch, scene_idx: int, steps: np.ndarray, poses: np.ndarray,
                    cfg: BEVConfig = BEVConfig(), style: RasterStyle = RasterStyle(),
                    threads: int = 1, prepared: ClipMap | None = None) -> np.ndarray:
    """Rasterise clip ``scene_idx`` at steps (B,) around world poses (B, 3): (B, C, H, W) uint8.

    Map and route are drawn from the clip's polylines, agents (logged, valid at the step)
    as oriented boxes; velocities are rotated into each pose's frame. Encoding:
    :mod:`rad2cli.sim.bev_codec`. Steps are clamped to the clip. Unknown channel names
    raise ValueError. ``threads`` > 1 splits the steps across the shared thread pool.
    ``prepared``: :func:`prepare_clip` of this clip with the same cfg and style.
    """
    steps = np.atleast_1d(np.asarray(steps, np.int64))
    s = int(scene_idx)
    return rasterize_samples(scene, np.full(len(steps), s), steps, poses, cfg, style, threads,
                             None if prepared is None else {s: prepared})


def rasterize_samples(scene: SceneBatch, scene_idx: np.ndarray, steps: np.ndarray, poses: np.ndarray,
                      cfg: BEVConfig = BEVConfig(), style: RasterStyle = RasterStyle(), threads: int = 1,
                      prepared: dict | None = None) -> np.ndarray:
    """Rasterise samples of any clips, clip ``scene_idx`` (B,) at ``steps`` (B,) around world
    poses (B, 3): (B, C, H, W) uint8, each exactly as :func:`rasterize_steps` draws it.

    All samples share one fine canvas and their coordinate maths is done at once, so a
    batch of one step from each of many clips costs about what as many steps of one clip
    do. ``prepared``: a dict clip index -> :func:`prepare_clip` of that clip with the same
    cfg and style, read and filled (reuse it across calls). ``threads`` > 1 splits the
    samples across the shared thread pool.
    """
    steps = np.atleast_1d(np.asarray(steps, np.int64))
    scene_idx = np.broadcast_to(np.asarray(scene_idx, np.int64), steps.shape)
    poses = np.asarray(poses, np.float64).reshape(-1, 3)
    channels = tuple(cfg.channels)
    unknown = [c for c in channels if c not in BEV_CHANNELS]
    if unknown:
        raise ValueError(f"raster channels {unknown} unknown; known: {BEV_CHANNELS}")
    ci = _channel_index(channels)
    B, C, H, W = len(steps), len(channels), cfg.height_px, cfg.width_px
    out = np.zeros((B, C, H, W), np.uint8)
    for c in VELOCITY_CHANNELS:
        if c in ci:
            out[:, ci[c]] = VEL_ZERO
    if B == 0:
        return out
    prepared = {} if prepared is None else prepared
    for s in np.unique(scene_idx).tolist():
        if s not in prepared:
            prepared[s] = prepare_clip(scene, s, cfg, style)
    ts = np.clip(steps, 0, scene.num_steps[scene_idx] - 1)
    order = np.argsort(scene_idx, kind="stable")  # a thread's samples: few clips
    job = _Raster(scene, cfg, style, prepared, ci, order, scene_idx, ts, poses, out)
    parallel_range(job, B, threads, min_per_thread=4)
    return out


class _Raster:
    """Draws samples order[lo:hi] of one :func:`rasterize_samples` call on one fine canvas (a
    channel at a time); the coordinate maths of all its samples is done at once."""

    def __init__(self, scene, cfg, style, prepared, ci, order, scene_idx, ts, poses, out):
        self.scene, self.cfg, self.style, self.prepared = scene, cfg, style, prepared
        self.order, self.scene_idx, self.ts, self.poses, self.out = order, scene_idx, ts, poses, out
        self.F = F = max(int(style.supersample), 1)
        occ = sorted((ci[c], c) for c in cfg.channels if c in OCCUPANCY_CHANNELS)
        self.rows = [r for r, _ in occ]  # output channel of each occupancy channel, in drawing order
        self.pos = {c: p for p, (_, c) in enumerate(occ)}  # name -> position in that order
        self.vel = [ci[n] if n in ci else None for n in VELOCITY_CHANNELS]
        self.radius = _view_radius(cfg)
        res = cfg.resolution_m  # the view (ego frame, m) and how far beyond it a line can reach into it
        self.view = (((cfg.ego_row_px - cfg.height_px) * res, cfg.ego_row_px * res),
                     ((cfg.ego_col_px - cfg.width_px) * res, cfg.ego_col_px * res))
        widest = max(style.line_width_px, style.route_width_px, 2 * style.lane_half_width_m / res)  # px
        self.reach = (widest + 2) * res + 1.0
        self.value, self.halvings = _reduction(F)
        self.code_scale = 255.0 / _FINE_VALUE  # see _reduction
        contiguous = bool(self.rows) and self.rows == list(range(self.rows[0], self.rows[0] + len(self.rows)))
        self.code_block = (self.rows[0], self.rows[-1] + 1) if self.halvings and contiguous else None

    def _to_px(self, pts: np.ndarray, c: np.ndarray, sn: np.ndarray, x0: np.ndarray, y0: np.ndarray,
               F: int) -> np.ndarray:
        """World points (..., 2) seen from poses with cos, sin and position x0, y0 (broadcast
        to (...)) -> fixed-point (1/16 px) OpenCV (col, row) pixels (..., 2) on a canvas ``F``
        times finer (its pixel centres at ``(u + 0.5) F - 0.5``): ego frame x = c dx + s dy,
        y = -s dx + c dy; col = ego_col - y / res, row = ego_row - x / res."""
        cfg = self.cfg
        dx = pts[..., 0] - x0
        dy = pts[..., 1] - y0
        res = cfg.resolution_m
        out = np.empty(dx.shape + (2,), np.int32)
        for d, (a, b, ego) in enumerate(((-sn, c, cfg.ego_col_px), (c, sn, cfg.ego_row_px))):
            local = a * dx  # d = 0: ego-frame y = -s dx + c dy -> column; d = 1: x = c dx + s dy -> row
            local += b * dy
            px = ego - local / res
            if F != 1:
                px += 0.5
                px *= F
                px -= 0.5
            px *= _ONE
            np.rint(px, out=px)
            out[..., d] = px
        return out

    def _map_draws(self, cms: list[ClipMap], c, sn, poses, Hf: int, Wf: int) -> list[dict]:
        """Per sample, canvas position -> [(fill, thickness, pieces)] of the map layers it draws.

        Polygons: without the vertices that cannot change a pixel (:func:`_fill_vertices`).
        Lines: chunks whose bounding circle misses the view (widened by more than any line's
        half width) are skipped. The points of all samples' polygons and other chunks are
        moved into their pixel frames in one transform; each line is drawn as its runs of
        segments that can touch the canvas (a segment wholly beyond one canvas edge by more
        than the half width draws nothing; OpenCV draws a thick polyline as the union of
        per-segment quads and per-vertex discs, so the runs draw the same pixels)."""
        n = len(cms)
        K = [len(cm.lo) for cm in cms]
        rep = np.repeat(np.arange(n), K)
        centre = np.concatenate([cm.centre for cm in cms])
        dx, dy = centre[:, 0] - poses[rep, 0], centre[:, 1] - poses[rep, 1]
        cr, sr = c[rep], sn[rep]
        ex, ey = cr * dx + sr * dy, cr * dy - sr * dx  # chunk centres in the ego frame (m)
        r = np.concatenate([cm.radius for cm in cms]) + self.reach
        (x0, x1), (y0, y1) = self.view
        ok = (ex > x0 - r) & (ex < x1 + r) & (ey > y0 - r) & (ey < y1 + r)
        kept = np.flatnonzero(ok)
        parts, counts = [], np.zeros(n, np.int64)
        local = np.zeros(0, np.int64)
        if kept.size:
            lo = np.concatenate([cm.lo for cm in cms])[kept]
            # a kept chunk's last point is the next one's first when that one is kept too
            # (a clip's last chunk does not continue, so this never reaches the next sample)
            cont = np.concatenate([cm.cont for cm in cms])[kept] & ok[np.minimum(kept + 1, len(ok) - 1)]
            lens = np.concatenate([cm.hi for cm in cms])[kept] - lo + ~cont
            ends = np.cumsum(lens)
            local = np.arange(int(ends[-1])) + np.repeat(lo - (ends - lens), lens)  # point rows in each clip
            counts = np.bincount(rep[kept], weights=lens, minlength=n).astype(np.int64)
            bounds = np.cumsum(np.concatenate([[0], counts])).tolist()
            parts = [np.take(cm.rec, local[bounds[j]:bounds[j + 1]], axis=0) for j, cm in enumerate(cms)]
        fparts = self._fill_points(cms, c, sn, poses)
        fill_counts = [len(f) for f in fparts]
        nl = len(local)
        if nl + sum(fill_counts) == 0:
            return [{} for _ in cms]
        rec = np.concatenate(parts + fparts)
        owner = np.concatenate([np.repeat(np.arange(n), counts), np.repeat(np.arange(n), fill_counts)])
        px = self._to_px(rec[:, :2], c[owner], sn[owner], poses[owner, 0], poses[owner, 1], self.F)
        draws = [{} for _ in cms]
        if len(px) > nl:  # polygons: the kept points of each, in order
            poly_off = np.cumsum([0] + [len(cm.fill_polys) for cm in cms[:-1]])
            pid = rec[nl:, 2].astype(np.int64) + np.repeat(poly_off, fill_counts)  # polygons numbered across samples
            starts = np.flatnonzero(np.concatenate([[True], pid[1:] != pid[:-1]]))
            ends = np.append(starts[1:], len(pid))
            prev, nxt = np.arange(len(pid)) - 1, np.arange(len(pid)) + 1
            prev[starts], nxt[ends - 1] = ends - 1, starts
            useful = _fill_vertices(px[nl:, 1], prev, nxt, Hf)
            polys = [(j, li) for j, cm in enumerate(cms) for li, _, _ in cm.fill_polys]
            for a, b, g in zip(starts.tolist(), ends.tolist(), pid[starts].tolist()):
                q = px[nl + a:nl + b][useful[a:b]]
                if len(q):
                    j, li = polys[g]
                    draws[j].setdefault(li, []).append(q)
        if nl:
            x, y, m = px[:nl, 0], px[:nl, 1], rec[:nl, 2]
            code = rec[:nl, 3].astype(np.int64)
            side = (x < -m).view(np.uint8) | ((x > (Wf - 1) * _ONE + m).view(np.uint8) << 1)
            side |= (y < -m).view(np.uint8) << 2
            side |= (y > (Hf - 1) * _ONE + m).view(np.uint8) << 3
            keep = np.zeros(nl + 1, np.int8)  # [g + 1]: segment g -> g + 1 is drawn
            keep[1:-1] = (code[:-1] & 1).astype(bool) & (local[1:] == local[:-1] + 1) & (
                owner[1:nl] == owner[:nl - 1]) & ((side[:-1] & side[1:]) == 0)
            d = np.diff(keep)
            first = np.flatnonzero(d == 1)  # runs of drawn segments a .. b - 1: points a .. b
            for a, b, j, li in zip(first.tolist(), np.flatnonzero(d == -1).tolist(), owner[first].tolist(),
                                   (code[first] >> 1).tolist()):
                draws[j].setdefault(li, []).append(px[a:b + 1])
        out = []
        for cm, dj in zip(cms, draws):
            per = {}
            for li, pieces in dj.items():
                lay = cm.layers[li]
                per.setdefault(self.pos[lay.name], []).append((lay.fill, lay.thick, pieces))
            out.append(per)
        return out

    def _fill_points(self, cms: list[ClipMap], c, sn, poses) -> list[np.ndarray]:
        """Per sample, the rows of its polygons' points worth transforming (M_j, 4): a chunk
        of a polygon that lies wholly above the view (or wholly below) keeps only its first
        and last point, which :func:`_fill_vertices` allows (its points all have both
        neighbours on that side)."""
        M = [len(cm.fill) for cm in cms]
        if not sum(M):
            return [np.zeros((0, 4)) for _ in cms]
        K = [len(cm.fill_lo) for cm in cms]
        rep = np.repeat(np.arange(len(cms)), K)
        centre = np.concatenate([cm.fill_centre for cm in cms])
        ex = c[rep] * (centre[:, 0] - poses[rep, 0]) + sn[rep] * (centre[:, 1] - poses[rep, 1])  # ego-frame x (m)
        r = np.concatenate([cm.fill_radius for cm in cms]) + 0.5 * self.cfg.resolution_m + 1.0
        (x0, x1), _ = self.view
        off = np.cumsum([0] + M).tolist()  # the samples' points as one array
        lo = np.concatenate([cm.fill_lo + o for cm, o in zip(cms, off)])
        hi = np.concatenate([cm.fill_hi + o for cm, o in zip(cms, off)])
        drop = ((ex - r > x1) | (ex + r < x0)) & (hi - lo >= 2)
        d = np.zeros(off[-1] + 1, np.int32)
        d[lo[drop] + 1] = 1
        d[hi[drop]] = -1
        kept = np.flatnonzero(np.cumsum(d[:-1]) == 0)
        bounds = np.searchsorted(kept, off).tolist()
        return [np.take(cm.fill, kept[bounds[j]:bounds[j + 1]] - off[j], axis=0) for j, cm in enumerate(cms)]

    def __call__(self, lo: int, hi: int) -> None:
        cfg, style, F, sc = self.cfg, self.style, self.F, self.scene
        H, W, Hf, Wf = cfg.height_px, cfg.width_px, cfg.height_px * F, cfg.width_px * F
        ks = self.order[lo:hi]
        s_b, ts, poses = self.scene_idx[ks], self.ts[ks], self.poses[ks]
        n = len(ks)
        # one fine canvas, drawn, filtered and cleared a channel at a time (it stays in cache)
        fine = np.zeros((Hf, Wf), np.uint8)
        half = [np.empty((Hf >> i, Wf >> i), np.uint8) for i in range(1, self.halvings)]
        ids = np.zeros((H, W), np.uint8) if any(c is not None for c in self.vel) else None
        c = np.array([math.cos(p) for p in poses[:, 2].tolist()])
        sn = np.array([math.sin(p) for p in poses[:, 2].tolist()])
        draws = self._map_draws([self.prepared[s] for s in s_b.tolist()], c, sn, poses, Hf, Wf)

        # Agents valid at each step and near enough to touch the view, all samples at once.
        ap = sc.agent_pose[s_b, :, ts]  # (n, A, 3)
        near = sc.agent_valid[s_b, :, ts] & (
            np.hypot(ap[..., 0] - poses[:, None, 0], ap[..., 1] - poses[:, None, 1]) < self.radius)
        groups = {self.pos[name]: near & np.isin(sc.agent_kind[s_b], kinds)
                  for name, kinds in (("vehicle", _VEHICLE_KINDS), ("pedestrian_cyclist", _VRU_KINDS))
                  if name in self.pos}
        fine_px = hard_px = code = None
        near_any = near.any(1).tolist()
        if any(near_any):
            size = np.maximum(sc.agent_size[s_b], style.min_agent_size_m)  # (n, A, 2)
            cb, sb = c[:, None, None], sn[:, None, None]
            xb, yb = poses[:, 0, None, None], poses[:, 1, None, None]
            # OpenCV fills every pixel a polygon touches (≈ half a pixel beyond each edge):
            # shrink boxes by half a fine pixel per side so coverage matches the true area.
            shrink = cfg.resolution_m / F
            box = box_corners(ap[..., 0], ap[..., 1], ap[..., 2], size[..., 0] - shrink, size[..., 1] - shrink)
            fine_px = self._to_px(box, cb, sb, xb, yb, F)  # (n, A, 4, 2)
            # fine rows each group's boxes can touch, per sample
            big = np.iinfo(np.int32).max
            rows = {p: ((np.where(g[..., None], fine_px[..., 1], big).min((1, 2)) // _ONE - 2).tolist(),
                        (np.where(g[..., None], fine_px[..., 1], -big).max((1, 2)) // _ONE + 3).tolist())
                    for p, g in groups.items()}
            if ids is not None:
                hard = box_corners(ap[..., 0], ap[..., 1], ap[..., 2], size[..., 0] - cfg.resolution_m,
                                   size[..., 1] - cfg.resolution_m)  # same half-pixel fill compensation
                hard_px = self._to_px(hard, cb, sb, xb, yb, 1)
                m = near[..., None, None]  # pixels (col, row) each sample's boxes can touch
                box_lo = (np.where(m, hard_px, big).min((1, 2)) // _ONE - 2).tolist()
                box_hi = (np.where(m, hard_px, -big).max((1, 2)) // _ONE + 3).tolist()
                v = sc.agent_vel[s_b, :, ts]  # (n, A, 2) world -> ego frame
                vel = np.stack([c[:, None] * v[..., 0] + sn[:, None] * v[..., 1],
                                -sn[:, None] * v[..., 0] + c[:, None] * v[..., 1]], -1)
                code = np.clip(np.rint(VEL_ZERO + VEL_SCALE * vel), 0, 255).astype(np.uint8)

        for j in range(n):
            k = int(ks[j])
            out = self.out[k]
            for p, row in enumerate(self.rows):
                r0 = r1 = 0
                for fill, thick, pieces in draws[j].get(p, ()):
                    if fill:
                        cv2.fillPoly(fine, pieces, self.value, cv2.LINE_8, _SHIFT)
                    else:
                        cv2.polylines(fine, pieces, False, self.value, thick, cv2.LINE_8, _SHIFT)
                    r0, r1 = 0, Hf
                if p in groups and near_any[j]:
                    sel = np.flatnonzero(groups[p][j])
                    if sel.size:
                        cv2.fillPoly(fine, list(fine_px[j, sel]), self.value, cv2.LINE_8, _SHIFT)
                        a0, a1 = rows[p][0][j], rows[p][1][j]
                        r0, r1 = (max(min(a0, r0) if r1 > r0 else a0, 0), min(max(a1, r1), Hf))
                if r1 - r0 == Hf:
                    self._filter(fine, half, out[row])
                    fine.fill(0)
                elif r1 > r0:
                    self._filter_rows(fine, half, out[row], r0, r1)
                    fine[r0:r1] = 0
            if ids is not None and near_any[j]:
                idx = np.flatnonzero(near[j])
                self._velocity(k, ids, hard_px[j, idx], code[j, idx], box_lo[j], box_hi[j])
            if self.code_block:  # reduced values -> coverage codes, all occupancy channels in one pass
                blk = out[self.code_block[0]:self.code_block[1]]
                blk = blk.reshape(-1, blk.shape[-1])
                cv2.convertScaleAbs(blk, dst=blk, alpha=self.code_scale)

    def _filter(self, src: np.ndarray, half: list[np.ndarray], dst: np.ndarray) -> None:
        """Box-filter fine rows ``src`` (F times ``dst``'s rows) into ``dst``."""
        if self.F == 1:
            dst[:] = src
            return
        for buf in half:
            cv2.resize(src, (buf.shape[1], buf.shape[0]), dst=buf, interpolation=cv2.INTER_AREA)
            src = buf
        cv2.resize(src, (dst.shape[1], dst.shape[0]), dst=dst, interpolation=cv2.INTER_AREA)
        if self.halvings and not self.code_block:
            cv2.convertScaleAbs(dst, dst=dst, alpha=self.code_scale)

    def _filter_rows(self, fine: np.ndarray, half: list[np.ndarray], dst: np.ndarray, r0: int, r1: int) -> None:
        """Box-filter fine rows [r0, r1) (widened to whole output rows) into ``dst``."""
        F = self.F
        o0, o1 = r0 // F, -(-r1 // F)
        self._filter(fine[o0 * F:o1 * F], [h[(o0 * F) >> i:(o1 * F) >> i] for i, h in enumerate(half, 1)],
                     dst[o0:o1])

    def _velocity(self, k: int, ids: np.ndarray, px: np.ndarray, code: np.ndarray, lo: list, hi: list) -> None:
        """Velocity codes (n, 2) of agents with hard-edged boxes px (n, 4, 2) inside their
        boxes (later agents on top, as drawing them one by one would); lo, hi: the (col,
        row) pixel range the boxes can touch."""
        H, W = ids.shape
        if hi[0] < 0 or hi[1] < 0 or lo[0] >= W or lo[1] >= H:
            return  # no agent box touches the view
        n = len(px)
        if n > 255:  # more agents than an index image holds: one at a time
            for j in range(n):
                for d, ch in enumerate(self.vel):
                    if ch is not None:
                        cv2.fillPoly(self.out[k, ch], [px[j]], int(code[j, d]), cv2.LINE_8, _SHIFT)
            return
        r0, r1 = max(int(lo[1]), 0), min(int(hi[1]), H)  # rows the boxes can touch
        band = ids[r0:r1]
        band[:] = 0
        for j in range(n):
            cv2.fillPoly(ids, [px[j]], j + 1, cv2.LINE_8, _SHIFT)
        lut = np.full((2, 256), VEL_ZERO, np.uint8)
        lut[:, 1:n + 1] = code.T
        for d, ch in enumerate(self.vel):
            if ch is not None:
                cv2.LUT(band, lut[d], dst=self.out[k, ch, r0:r1])


def rasterize(scene: SceneBatch, scene_idx: int, step: int, pose: np.ndarray,
              cfg: BEVConfig = BEVConfig(), style: RasterStyle = RasterStyle()) -> np.ndarray:
    """One clip step around a world pose (3,): (C, H, W) uint8 (see :func:`rasterize_steps`)."""
    return rasterize_steps(scene, scene_idx, np.array([step]), np.asarray(pose)[None], cfg, style)[0]
