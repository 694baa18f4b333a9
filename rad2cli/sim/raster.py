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
whole canvas, which it replaced; ``tests/sim/test_bev.py`` pins known values):

- a clip's map is one flat point array per channel, moved into each step's pixel frame
  by one vectorised transform; polyline segments wholly beyond one edge of the canvas
  (by more than the line's half width) are dropped, since OpenCV draws a thick polyline
  as the union of per-segment quads and per-vertex discs;
- the fine canvas is drawn with value 64 and halved by 2×2 ``INTER_AREA`` steps (OpenCV's
  vectorised case; a 4×4 area filter is ~7× slower): the averages stay exact integers,
  and one exact scaling maps them to the coverage code ``round(255 · n / F²)``;
- only the rows a channel drew on are cleared and filtered; agents' velocities are drawn
  as one agent-index image and looked up per channel;
- steps of a call can be split across the shared thread pool (``threads``).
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


@dataclass
class ClipMap:
    """A clip's static map prepared for drawing (:func:`prepare_clip`): one layer per
    occupancy channel, and all their points in one (N, 2) world array (layer i is rows
    offsets[i]..offsets[i+1])."""

    layers: list[_Layer]
    pts: np.ndarray
    offsets: list[int]


def prepare_clip(scene: SceneBatch, scene_idx: int, cfg: BEVConfig = BEVConfig(),
                 style: RasterStyle = RasterStyle()) -> ClipMap:
    """The part of rasterising clip ``scene_idx`` that does not depend on the step: keep it
    and pass it to :func:`rasterize_steps` when drawing a clip a few steps at a time."""
    F = max(int(style.supersample), 1)
    layers = _clip_layers(scene, int(scene_idx), tuple(cfg.channels), cfg, style, F)
    pts = np.concatenate([lay.pts for lay in layers]) if layers else np.zeros((0, 2))
    return ClipMap(layers, pts, np.cumsum([0] + [len(lay.pts) for lay in layers]).tolist())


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
    poses = np.asarray(poses, np.float64).reshape(-1, 3)
    channels = tuple(cfg.channels)
    unknown = [c for c in channels if c not in BEV_CHANNELS]
    if unknown:
        raise ValueError(f"raster channels {unknown} unknown; known: {BEV_CHANNELS}")
    ci = _channel_index(channels)
    B, C, H, W = len(steps), len(channels), cfg.height_px, cfg.width_px
    out = np.zeros((B, C, H, W), np.uint8)
    vel = [ci[n] if n in ci else None for n in VELOCITY_CHANNELS]
    for c in vel:
        if c is not None:
            out[:, c] = VEL_ZERO
    s = int(scene_idx)
    F = max(int(style.supersample), 1)
    prepared = prepared if prepared is not None else prepare_clip(scene, s, cfg, style)
    occ = [c for c in channels if c in OCCUPANCY_CHANNELS]
    T = int(scene.num_steps[s])
    ts = np.clip(steps, 0, T - 1)
    job = _StepRaster(scene, s, cfg, style, F, prepared, occ, ci, vel, poses, ts, out)
    parallel_range(job, B, threads, min_per_thread=4)
    return out


class _StepRaster:
    """Draws steps lo..hi of one :func:`rasterize_steps` call (one canvas per call); the
    coordinate maths of all its steps is done at once."""

    def __init__(self, scene, s, cfg, style, F, prepared: ClipMap, occ, ci, vel, poses, ts, out):
        self.scene, self.s, self.cfg, self.style, self.F = scene, s, cfg, style, F
        self.layers, self.occ, self.ci, self.vel = prepared.layers, occ, ci, vel
        self.poses, self.ts, self.out = poses, ts, out
        self.radius = _view_radius(cfg)
        self.value, self.halvings = _reduction(F)
        self.code_scale = 255.0 / _FINE_VALUE  # see _reduction
        rows = sorted(ci[c] for c in occ)
        contiguous = bool(rows) and rows == list(range(rows[0], rows[0] + len(rows)))
        self.code_block = (rows[0], rows[-1] + 1) if self.halvings and contiguous else None
        self.pts, self.offsets = prepared.pts, prepared.offsets  # one transform for all layers and steps

    def _to_px(self, pts: np.ndarray, poses: np.ndarray, F: int) -> np.ndarray:
        """World points (B, ..., 2) (or (N, 2) shared by all) around poses (B, 3) ->
        fixed-point (1/16 px) OpenCV (col, row) pixels (B, ..., 2) on a canvas ``F`` times
        finer (its pixel centres at ``(u + 0.5) F - 0.5``): ego frame x = c dx + s dy,
        y = -s dx + c dy; col = ego_col - y / res, row = ego_row - x / res."""
        B, cfg = len(poses), self.cfg
        shape = (B,) + (1,) * max(pts.ndim - 2, 1)
        c = np.array([math.cos(p) for p in poses[:, 2].tolist()]).reshape(shape)
        sn = np.array([math.sin(p) for p in poses[:, 2].tolist()]).reshape(shape)
        dx = pts[..., 0] - poses[:, 0].reshape(shape)
        dy = pts[..., 1] - poses[:, 1].reshape(shape)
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

    def _pieces(self, px: np.ndarray, lay: _Layer, Hf: int, Wf: int) -> list[list[np.ndarray]]:
        """Per step, the part of each polyline from its first to its last segment that can
        touch the canvas (segments wholly beyond one canvas edge by more than the half width
        draw nothing; the ones between are kept). px: (B, N, 2) fixed point."""
        m = (lay.thick // 2 + 2) * _ONE
        x, y = px[..., 0], px[..., 1]
        side = np.stack([x < -m, x > (Wf - 1) * _ONE + m, y < -m, y > (Hf - 1) * _ONE + m], -1)
        keep = np.zeros(x.shape, bool)
        keep[:, :-1] = lay.seg[:-1] & ~(side[:, :-1] & side[:, 1:]).any(-1)
        n = x.shape[1]
        pos = np.arange(n)
        first = np.minimum.reduceat(np.where(keep, pos, n), lay.starts, axis=1).tolist()
        last = np.maximum.reduceat(np.where(keep, pos, -1), lay.starts, axis=1).tolist()
        return [[pk[f:l + 2] for f, l in zip(fk, lk) if l >= f] for pk, fk, lk in zip(px, first, last)]

    def __call__(self, lo: int, hi: int) -> None:
        cfg, style, F, sc, s = self.cfg, self.style, self.F, self.scene, self.s
        H, W, Hf, Wf = cfg.height_px, cfg.width_px, cfg.height_px * F, cfg.width_px * F
        poses, ts = self.poses[lo:hi], self.ts[lo:hi]
        canvas = {name: np.zeros((Hf, Wf), np.uint8) for name in self.occ}
        half = [np.empty((Hf >> i, Wf >> i), np.uint8) for i in range(1, self.halvings)]
        ids = np.zeros((H, W), np.uint8) if any(c is not None for c in self.vel) else None
        shrink = cfg.resolution_m / F

        px_all = self._to_px(self.pts, poses, F)  # (B, N, 2)
        draws = []  # per layer: (name, per-step list of pieces, fill)
        for lay, a, b in zip(self.layers, self.offsets[:-1], self.offsets[1:]):
            px = px_all[:, a:b]
            if lay.fill:
                per = [[pk[p0:p1] for p0, p1 in zip(lay.starts.tolist(), lay.ends.tolist())] for pk in px]
            else:
                per = self._pieces(px, lay, Hf, Wf)
            draws.append((lay, per))

        # Agents valid at each step and near enough to touch the view, all steps at once.
        ap = np.moveaxis(sc.agent_pose[s][:, ts], 1, 0)  # (B, A, 3)
        near = np.moveaxis(sc.agent_valid[s][:, ts], 1, 0) & (
            np.hypot(ap[..., 0] - poses[:, None, 0], ap[..., 1] - poses[:, None, 1]) < self.radius)
        size = np.maximum(sc.agent_size[s], style.min_agent_size_m)  # (A, 2)
        kind = sc.agent_kind[s]
        groups = [(name, np.isin(kind, kinds)) for name, kinds in (("vehicle", _VEHICLE_KINDS),
                                                                   ("pedestrian_cyclist", _VRU_KINDS))
                  if name in canvas]
        fine_px = hard_px = None
        if near.any():
            # OpenCV fills every pixel a polygon touches (≈ half a pixel beyond each edge):
            # shrink boxes by half a fine pixel per side so coverage matches the true area.
            fine = box_corners(ap[..., 0], ap[..., 1], ap[..., 2], size[:, 0] - shrink, size[:, 1] - shrink)
            fine_px = self._to_px(fine, poses, F)  # (B, A, 4, 2)
            if ids is not None:
                hard = box_corners(ap[..., 0], ap[..., 1], ap[..., 2], size[:, 0] - cfg.resolution_m,
                                   size[:, 1] - cfg.resolution_m)  # same half-pixel fill compensation
                hard_px = self._to_px(hard, poses, 1)

        dirty = {name: (0, 0) for name in self.occ}  # fine rows drawn on by the previous step
        for j in range(hi - lo):
            k = lo + j
            for name, (r0, r1) in dirty.items():
                if r1 > r0:
                    canvas[name][r0:r1] = 0
            span = dict.fromkeys(self.occ, (0, 0))
            for lay, per in draws:
                if not per[j]:
                    continue
                if lay.fill:
                    cv2.fillPoly(canvas[lay.name], per[j], self.value, cv2.LINE_8, _SHIFT)
                else:
                    cv2.polylines(canvas[lay.name], per[j], False, self.value, lay.thick, cv2.LINE_8, _SHIFT)
                span[lay.name] = (0, Hf)
            idx = np.flatnonzero(near[j]) if fine_px is not None else ()
            if len(idx):
                for name, is_kind in groups:
                    sel = idx[is_kind[idx]]
                    if sel.size:
                        px = fine_px[j, sel]
                        cv2.fillPoly(canvas[name], list(px), self.value, cv2.LINE_8, _SHIFT)
                        r0, r1 = int(px[..., 1].min()) // _ONE - 2, int(px[..., 1].max()) // _ONE + 3
                        o0, o1 = span[name]
                        span[name] = (max(min(r0, o0) if o1 > o0 else r0, 0), min(max(r1, o1), Hf))
                if ids is not None:
                    self._velocity(k, ids, hard_px[j, idx], sc.agent_vel[s, idx, int(ts[j])], poses[j])
            for name, (r0, r1) in span.items():
                dirty[name] = (r0, r1) if r1 > r0 else (0, 0)
                if r1 > r0:
                    self._reduce(canvas[name], self.out[k, self.ci[name]], r0, r1, half)
            if self.code_block:  # reduced values -> coverage codes, all occupancy channels in one pass
                blk = self.out[k, self.code_block[0]:self.code_block[1]]
                blk = blk.reshape(-1, blk.shape[-1])
                cv2.convertScaleAbs(blk, dst=blk, alpha=self.code_scale)

    def _reduce(self, fine: np.ndarray, dst: np.ndarray, r0: int, r1: int, half: list[np.ndarray]) -> None:
        """Box-filter fine rows [r0, r1) (widened to whole output rows) into ``dst``."""
        F = self.F
        if F == 1:
            dst[r0:r1] = fine[r0:r1]
            return
        o0, o1 = r0 // F, -(-r1 // F)
        src = fine[o0 * F:o1 * F]
        W = dst.shape[1]
        if not self.halvings:
            cv2.resize(src, (W, o1 - o0), dst=dst[o0:o1], interpolation=cv2.INTER_AREA)
            return
        for i in range(1, self.halvings):
            buf = half[i - 1][(o0 * F) >> i:(o1 * F) >> i]
            cv2.resize(src, (buf.shape[1], buf.shape[0]), dst=buf, interpolation=cv2.INTER_AREA)
            src = buf
        cv2.resize(src, (W, o1 - o0), dst=dst[o0:o1], interpolation=cv2.INTER_AREA)
        if not self.code_block:
            cv2.convertScaleAbs(dst[o0:o1], dst=dst[o0:o1], alpha=self.code_scale)

    def _velocity(self, k: int, ids: np.ndarray, px: np.ndarray, v: np.ndarray, pose: np.ndarray) -> None:
        """Ego-frame velocity codes of agents with hard-edged boxes px (n, 4, 2) and world
        velocities v (n, 2) inside their boxes (later agents on top, as drawing them one by
        one would)."""
        c, sn = math.cos(pose[2]), math.sin(pose[2])
        vel = np.stack([c * v[:, 0] + sn * v[:, 1], -sn * v[:, 0] + c * v[:, 1]], -1)
        code = np.clip(np.rint(VEL_ZERO + VEL_SCALE * vel), 0, 255).astype(np.uint8)
        H, W = ids.shape
        flat = px.reshape(-1, 2)
        lo, hi = flat.min(0) // _ONE - 2, flat.max(0) // _ONE + 3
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
        for d, ch in enumerate(self.vel):
            if ch is not None:
                lut = np.full(256, VEL_ZERO, np.uint8)
                lut[1:n + 1] = code[:, d]
                cv2.LUT(band, lut, dst=self.out[k, ch, r0:r1])


def rasterize(scene: SceneBatch, scene_idx: int, step: int, pose: np.ndarray,
              cfg: BEVConfig = BEVConfig(), style: RasterStyle = RasterStyle()) -> np.ndarray:
    """One clip step around a world pose (3,): (C, H, W) uint8 (see :func:`rasterize_steps`)."""
    return rasterize_steps(scene, scene_idx, np.array([step]), np.asarray(pose)[None], cfg, style)[0]
