"""BEV features of a clip: the semantic raster, its per-clip reference cache and providers.

Raster geometry is :class:`~rad2cli.sim.types.BEVConfig`: pixel (row r, col c) is at
ego-frame x = (ego_row_px - r) * res, y = (ego_col_px - c) * res (up is forward, left
is +y). Integer pixel coordinates are pixel *centres* (OpenCV's convention), so drawing
and :func:`rad2cli.sim.warp.warp` agree to sub-pixel accuracy.

Storage encoding (uint8, ``(C, H, W)``; one 150-step clip of 8 × 128 × 128 is 19.7 MB):

- occupancy channels (``drivable``, ``lane_center``, ``lane_boundary``, ``route``,
  ``vehicle``, ``pedestrian_cyclist``): 0..255 area coverage (drawn on a finer canvas and
  box-filtered, :class:`RasterStyle`), decoded ``u / 255`` → 0..1. Vehicles are kinds
  vehicle and static; pedestrians and cyclists share a channel; lane boundaries include
  road edges; crosswalks are not drawn.
- velocity channels (``agent_vx``, ``agent_vy``: ego-frame m/s of the agent under the
  pixel): ``128 + round(4 v)`` clipped to 0..255, i.e. 0.25 m/s steps within ±31.75 m/s,
  background 128; decoded ``(u - 128) / 4`` m/s (0 m/s off agents). Painted with hard
  edges inside each agent's box, so the value is exact there.

:func:`encode` / :func:`decode` convert between this and float32. The value that decodes
to 0 (0 for occupancy, 128 for velocity) is what the warp fills outside the reference view
(:func:`storage_zero`).

Layouts: :func:`rasterize` / :func:`rasterize_steps` return the classic ``(..., C, H, W)``;
the reference cache stores the planar ``(..., P, H, W, 4)``, P = ⌈C/4⌉ (:func:`to_planar`,
:func:`to_chw`): plane p is channels 4p..4p+3 channels-last, a contiguous 4-channel image
OpenCV warps without copies. :func:`decode` takes either and returns float32 (..., C, H, W).

Providers (:class:`BEVProvider`) hand the simulator reference features ``B_ref[t]`` of
logged steps around the logged ego pose: :class:`RasterProvider` rasterises each clip step
once, when first asked for (:class:`ReferenceBEV`, an LRU cache with a byte budget;
planar); :class:`PrecomputedProvider` serves a user's learned BEV features from
safetensors files (:func:`save_precomputed`; classic layout).
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable
from urllib.parse import quote

import cv2
import numpy as np

from rad2cli.errors import Rad2InputError
from rad2cli.geometry import box_corners
from rad2cli.sim.scene import SceneBatch
from rad2cli.sim.types import AGENT_KINDS, BEV_CHANNELS, BEVConfig

VELOCITY_CHANNELS = ("agent_vx", "agent_vy")
OCCUPANCY_CHANNELS = tuple(c for c in BEV_CHANNELS if c not in VELOCITY_CHANNELS)
VEL_ZERO = 128
"""uint8 code of 0 m/s."""
VEL_SCALE = 4.0
"""uint8 codes per m/s."""
PLANE = 4
"""Channels per plane of the planar layout (:func:`to_planar`)."""

_SHIFT = 4  # fixed-point bits of OpenCV drawing coordinates (1/16 px)
_VEHICLE_KINDS = (AGENT_KINDS.index("vehicle"), AGENT_KINDS.index("static"))
_VRU_KINDS = (AGENT_KINDS.index("pedestrian"), AGENT_KINDS.index("cyclist"))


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


def _channel_index(channels: tuple[str, ...]) -> dict[str, int]:
    return {c: i for i, c in enumerate(channels)}


def storage_zero(channels: tuple[str, ...], dtype=np.uint8) -> np.ndarray:
    """(C,) stored value that decodes to 0 for each raster channel (float32 storage: 0)."""
    z = np.zeros(len(channels), dtype=np.float64)
    if np.dtype(dtype) == np.uint8:
        z[[i for i, c in enumerate(channels) if c in VELOCITY_CHANNELS]] = VEL_ZERO
    return z


def _codec(channels: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel (scale, offset) with decoded = stored * scale + offset, shapes (C, 1, 1)."""
    scale = np.full(len(channels), 1.0 / 255.0, np.float32)
    offset = np.zeros(len(channels), np.float32)
    for i, c in enumerate(channels):
        if c in VELOCITY_CHANNELS:
            scale[i], offset[i] = 1.0 / VEL_SCALE, -VEL_ZERO / VEL_SCALE
    return scale[:, None, None], offset[:, None, None]


# ---------------------------------------------------------------------------------------
# Layouts: classic (..., C, H, W) and planar (..., P, H, W, 4)


def num_planes(C: int) -> int:
    """Planes of the planar layout holding C channels: ⌈C/4⌉."""
    return -(-int(C) // PLANE)


def is_planar(shape: tuple[int, ...], C: int, H: int | None = None, W: int | None = None) -> bool:
    """Whether an array of ``shape`` is planar (..., ⌈C/4⌉, H, W, 4) rather than classic
    (..., C, H, W). With H and W given this is unambiguous; without, a shape that fits both
    counts as classic."""
    shape = tuple(shape)
    if len(shape) < 4 or shape[-1] != PLANE or shape[-4] != num_planes(C):
        return False
    if H is not None and W is not None:
        return shape[-3:-1] == (H, W) and shape[-3:] != (C, H, W)
    return shape[-3] != C


def to_planar(bev: np.ndarray, fill: float = 0) -> np.ndarray:
    """Classic (..., C, H, W) -> planar (..., ⌈C/4⌉, H, W, 4), same dtype; channel c is slot
    c % 4 of plane c // 4, unused slots of the last plane hold ``fill``."""
    bev = np.asarray(bev)
    *lead, C, H, W = bev.shape
    P = num_planes(C)
    out = np.empty((*lead, P, H, W, PLANE), bev.dtype)
    flat_in = bev.reshape(-1, C, H, W)
    flat_out = out.reshape(-1, P, H, W, PLANE)
    if C % PLANE:
        flat_out[:, -1] = fill
    if bev.dtype == np.uint8 and C % PLANE == 0 and flat_in.flags.c_contiguous:
        for n in range(flat_in.shape[0]):  # cv2.merge interleaves ~3x faster than numpy
            for p in range(P):
                cv2.merge(list(flat_in[n, PLANE * p: PLANE * (p + 1)]), flat_out[n, p])
        return out
    for c in range(C):
        flat_out[:, c // PLANE, :, :, c % PLANE] = flat_in[:, c]
    return out


def to_chw(bev: np.ndarray, C: int) -> np.ndarray:
    """Planar (..., P, H, W, 4) -> classic (..., C, H, W) (contiguous, same dtype)."""
    bev = np.asarray(bev)
    *lead, P, H, W, _ = bev.shape
    return np.ascontiguousarray(np.moveaxis(bev, -1, -3).reshape(*lead, P * PLANE, H, W)[..., :C, :, :])


def _decode_planar(bev: np.ndarray, scale: np.ndarray, offset: np.ndarray, threads: int = 2) -> np.ndarray:
    """Planar (..., P, H, W, 4) -> float32 (..., C, H, W) ``stored * scale + offset`` with
    per-channel (C,) scale and offset: per item, cv2.split into planes, then one
    ``cv2.addWeighted`` (to float32) per run of channels with equal coefficients; items
    split across the warp's thread pool."""
    from rad2cli.sim.warp import parallel_range

    bev = np.asarray(bev)
    C = len(scale)
    if bev.dtype not in (np.uint8, np.float32):
        chw = to_chw(bev, C).astype(np.float32)
        return chw * scale[:, None, None].astype(np.float32) + offset[:, None, None].astype(np.float32)
    bev = np.ascontiguousarray(bev)
    *lead, P, H, W, _ = bev.shape
    src = bev.reshape(-1, P, H, W, PLANE)
    out = np.empty((src.shape[0], C, H, W), np.float32)
    runs, c0 = [], 0
    for c in range(1, C + 1):
        if c == C or (scale[c], offset[c]) != (scale[c0], offset[c0]):
            runs.append((c0, c, float(scale[c0]), float(offset[c0])))
            c0 = c

    def job(lo, hi):
        u = np.empty((P * PLANE, H, W), bev.dtype)
        planes = [list(u[PLANE * p: PLANE * (p + 1)]) for p in range(P)]
        flat = [(u[a:b].reshape((b - a) * H, W), a, b, sc, of) for a, b, sc, of in runs]
        for n in range(lo, hi):
            sn, on = src[n], out[n]
            for p in range(P):
                cv2.split(sn[p], planes[p])
            for s2, a, b, sc, of in flat:
                cv2.addWeighted(s2, sc, s2, 0.0, of, on[a:b].reshape((b - a) * H, W), cv2.CV_32F)

    parallel_range(job, src.shape[0], threads)
    return out.reshape(*lead, C, H, W)


def decode(bev: np.ndarray, channels: tuple[str, ...] = BEV_CHANNELS, layout: str | None = None) -> np.ndarray:
    """uint8 raster -> float32 (..., C, H, W): occupancy 0..1, velocity m/s.

    bev: classic (..., C, H, W) or planar (..., ⌈C/4⌉, H, W, 4) (``layout`` "chw" or
    "planar"; default guessed by :func:`is_planar`).
    """
    channels = tuple(channels)
    bev = np.asarray(bev)
    if layout is None:
        layout = "planar" if is_planar(bev.shape, len(channels)) else "chw"
    if layout == "planar":
        scale, offset = _codec(channels)
        return _decode_planar(bev, scale[:, 0, 0], offset[:, 0, 0])
    scale, offset = _codec(channels)
    out = bev.astype(np.float32)
    out *= scale
    out += offset
    return out


def encode(bev: np.ndarray, channels: tuple[str, ...] = BEV_CHANNELS) -> np.ndarray:
    """float32 raster (..., C, H, W) (occupancy 0..1, velocity m/s) -> uint8 storage."""
    scale, offset = _codec(tuple(channels))
    return np.clip(np.rint((np.asarray(bev, np.float32) - offset) / scale), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------
# Rasterisation


def _ego_to_pixel(xy: np.ndarray, cfg: BEVConfig) -> np.ndarray:
    """Ego-frame points (..., 2) -> OpenCV (col, row) pixel coordinates (..., 2)."""
    res = cfg.resolution_m
    return np.stack([cfg.ego_col_px - xy[..., 1] / res, cfg.ego_row_px - xy[..., 0] / res], -1)


def _fixed(px: np.ndarray) -> np.ndarray:
    return np.rint(px * (1 << _SHIFT)).astype(np.int32)


def _world_to_pixels(pts: np.ndarray, pose: np.ndarray, cfg: BEVConfig, F: int = 1) -> np.ndarray:
    """World points (..., 2) -> fixed-point pixel coordinates around ``pose`` (3,) on a
    canvas ``F`` times finer (its pixel centres sit at ``(u + 0.5) F - 0.5``)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = pts[..., 0] - pose[0], pts[..., 1] - pose[1]
    local = np.stack([c * dx + s * dy, -s * dx + c * dy], -1)
    px = _ego_to_pixel(local, cfg)
    return _fixed(px if F == 1 else (px + 0.5) * F - 0.5)


@dataclass
class _ClipMap:
    """A clip's static map as polylines, world frame, grouped by the channel they feed."""

    drivable_polys: list[np.ndarray]
    lane_centres: list[np.ndarray]
    boundaries: list[np.ndarray]
    route: list[np.ndarray]


def _clip_map(scene: SceneBatch, s: int) -> _ClipMap:
    clip = scene.clips[s]

    def pl(kinds, min_pts):
        return [np.stack([m.xs, m.ys], -1).astype(np.float64) for m in clip.map
                if m.kind in kinds and len(m.xs) >= min_pts]

    return _ClipMap(
        drivable_polys=pl(("drivable_area",), 3),
        lane_centres=pl(("lane_center",), 2),
        boundaries=pl(("lane_boundary", "road_edge"), 2),
        route=[scene.route[s, : max(int(scene.route_len[s]), 1)]],
    )


def _view_radius(cfg: BEVConfig) -> float:
    """Distance (m) from the ego to the farthest view corner, plus a margin."""
    h, w = cfg.height_px, cfg.width_px
    rows = max(cfg.ego_row_px, h - cfg.ego_row_px)
    cols = max(cfg.ego_col_px, w - cfg.ego_col_px)
    return math.hypot(rows, cols) * cfg.resolution_m + 10.0


def rasterize_steps(scene: SceneBatch, scene_idx: int, steps: np.ndarray, poses: np.ndarray,
                    cfg: BEVConfig = BEVConfig(), style: RasterStyle = RasterStyle()) -> np.ndarray:
    """Rasterise clip ``scene_idx`` at steps (K,) around world poses (K, 3): (K, C, H, W) uint8.

    Map and route are drawn from the clip's polylines, agents (logged, valid at the step)
    as oriented boxes; velocities are rotated into each pose's frame. Encoding: module
    docstring. Steps are clamped to the clip. Unknown channel names raise ValueError.
    """
    steps = np.atleast_1d(np.asarray(steps, np.int64))
    poses = np.asarray(poses, np.float64).reshape(-1, 3)
    channels = tuple(cfg.channels)
    unknown = [c for c in channels if c not in BEV_CHANNELS]
    if unknown:
        raise ValueError(f"raster channels {unknown} unknown; known: {BEV_CHANNELS}")
    ci = _channel_index(channels)
    K, C, H, W = len(steps), len(channels), cfg.height_px, cfg.width_px
    out = np.zeros((K, C, H, W), np.uint8)
    for name in VELOCITY_CHANNELS:
        if name in ci:
            out[:, ci[name]] = VEL_ZERO
    s = int(scene_idx)
    cmap = _clip_map(scene, s)
    F = max(int(style.supersample), 1)
    occ = [c for c in channels if c in OCCUPANCY_CHANNELS]
    canvas = np.zeros((len(occ), H * F, W * F), np.uint8)
    plane = {c: canvas[i] for i, c in enumerate(occ)}
    radius = _view_radius(cfg)
    lane_thick = max(int(round(2 * style.lane_half_width_m / cfg.resolution_m * F)), 1)
    T = int(scene.num_steps[s])

    for k in range(K):
        pose, t = poses[k], int(np.clip(steps[k], 0, T - 1))
        canvas[:] = 0
        to_px = lambda lst: [_world_to_pixels(p, pose, cfg, F) for p in lst]  # noqa: E731
        if "drivable" in plane:
            if cmap.drivable_polys:
                cv2.fillPoly(plane["drivable"], to_px(cmap.drivable_polys), 255, cv2.LINE_8, _SHIFT)
            elif cmap.lane_centres:
                cv2.polylines(plane["drivable"], to_px(cmap.lane_centres), False, 255, lane_thick,
                              cv2.LINE_8, _SHIFT)
        for name, lst, thick in (("lane_center", cmap.lane_centres, style.line_width_px),
                                 ("lane_boundary", cmap.boundaries, style.line_width_px),
                                 ("route", cmap.route, style.route_width_px)):
            if name in plane and lst:
                cv2.polylines(plane[name], to_px(lst), False, 255, thick * F, cv2.LINE_8, _SHIFT)

        # Agents valid at this step and near enough to touch the view.
        ap = scene.agent_pose[s, :, t]
        near = scene.agent_valid[s, :, t] & (np.hypot(ap[:, 0] - pose[0], ap[:, 1] - pose[1]) < radius)
        idx = np.flatnonzero(near)
        if idx.size:
            size = np.maximum(scene.agent_size[s, idx], style.min_agent_size_m)
            # OpenCV fills every pixel a polygon touches (≈ half a pixel beyond each edge):
            # shrink boxes by half a fine pixel per side so coverage matches the true area.
            shrink = cfg.resolution_m / F
            fine = box_corners(ap[idx, 0], ap[idx, 1], ap[idx, 2], size[:, 0] - shrink, size[:, 1] - shrink)
            kind = scene.agent_kind[s, idx]
            for name, kinds in (("vehicle", _VEHICLE_KINDS), ("pedestrian_cyclist", _VRU_KINDS)):
                sel = np.isin(kind, kinds)
                if name in plane and sel.any():
                    cv2.fillPoly(plane[name], list(_world_to_pixels(fine[sel], pose, cfg, F)), 255,
                                 cv2.LINE_8, _SHIFT)
            if "agent_vx" in ci or "agent_vy" in ci:
                hard = box_corners(ap[idx, 0], ap[idx, 1], ap[idx, 2], size[:, 0] - cfg.resolution_m,
                                   size[:, 1] - cfg.resolution_m)  # same half-pixel fill compensation
                px = _world_to_pixels(hard, pose, cfg, 1)
                c, sn = math.cos(pose[2]), math.sin(pose[2])
                v = scene.agent_vel[s, idx, t]
                vel = np.stack([c * v[:, 0] + sn * v[:, 1], -sn * v[:, 0] + c * v[:, 1]], -1)
                code = np.clip(np.rint(VEL_ZERO + VEL_SCALE * vel), 0, 255).astype(np.int64)
                for j in range(len(idx)):  # one colour per agent; hard edges keep the value exact
                    for d, name in enumerate(VELOCITY_CHANNELS):
                        if name in ci:
                            cv2.fillPoly(out[k, ci[name]], [px[j]], int(code[j, d]), cv2.LINE_8, _SHIFT)
        for name, p in plane.items():
            if F == 1:
                out[k, ci[name]] = p
            else:  # box-filter down to coverage
                cv2.resize(p, (W, H), dst=out[k, ci[name]], interpolation=cv2.INTER_AREA)
    return out


def rasterize(scene: SceneBatch, scene_idx: int, step: int, pose: np.ndarray,
              cfg: BEVConfig = BEVConfig(), style: RasterStyle = RasterStyle()) -> np.ndarray:
    """One clip step around a world pose (3,): (C, H, W) uint8 (see :func:`rasterize_steps`)."""
    return rasterize_steps(scene, scene_idx, np.array([step]), np.asarray(pose)[None], cfg, style)[0]


# ---------------------------------------------------------------------------------------
# Reference cache and providers


class _LRU:
    """Arrays keyed by clip id, evicted least-recently-used beyond ``max_bytes``."""

    def __init__(self, max_bytes: int):
        self.max_bytes = int(max_bytes)
        self._d: OrderedDict[str, np.ndarray] = OrderedDict()
        self.hits = 0
        self.misses = 0

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self._d.values())

    def get(self, key: str):
        a = self._d.get(key)
        if a is None:
            self.misses += 1
            return None
        self.hits += 1
        self._d.move_to_end(key)
        return a

    def put(self, key: str, arr: np.ndarray) -> None:
        self._d[key] = arr
        self._d.move_to_end(key)
        total = self.nbytes
        while total > self.max_bytes and len(self._d) > 1:  # never evict what was just added
            _, old = self._d.popitem(last=False)
            total -= old.nbytes

    def clear(self) -> None:
        self._d.clear()


def _gather(clip_arrays: dict[int, np.ndarray], scene: SceneBatch, scene_idx: np.ndarray,
            steps: np.ndarray) -> np.ndarray:
    first = next(iter(clip_arrays.values()))
    out = np.empty((len(steps),) + first.shape[1:], first.dtype)
    for s, arr in clip_arrays.items():
        sel = np.flatnonzero(scene_idx == s)
        out[sel] = arr[np.clip(steps[sel], 0, min(int(scene.num_steps[s]), len(arr)) - 1)]
    return out


def _broadcast_idx(scene_idx, steps) -> tuple[np.ndarray, np.ndarray]:
    steps = np.atleast_1d(np.asarray(steps, np.int64))
    scene_idx = np.broadcast_to(np.asarray(scene_idx, np.int64), steps.shape)
    return scene_idx, steps


class _ClipRasters:
    """One clip's reference rasters, filled step by step: planar (T, P, H, W, 4) uint8 and
    the (T,) mask of steps rasterised so far."""

    def __init__(self, T: int, cfg: BEVConfig):
        C = len(cfg.channels)
        self.data = np.empty((T, num_planes(C), cfg.height_px, cfg.width_px, PLANE), np.uint8)
        self.filled = np.zeros(T, bool)

    @property
    def nbytes(self) -> int:
        return self.data.nbytes


class ReferenceBEV:
    """Reference rasters ``B_ref[t]`` of a clip's steps around the logged ego pose.

    Stored planar (uint8, (T, P, H, W, 4), :func:`to_planar`) per clip in an LRU cache
    keyed by clip id with a byte budget (a clip's whole array counts from its first use).
    Steps are rasterised lazily, the first time they are asked for: with ``h_reuse`` = 4
    only every 4th step is ever observed.
    """

    def __init__(self, cfg: BEVConfig = BEVConfig(), style: RasterStyle = RasterStyle(),
                 max_bytes: int = 2 << 30):
        self.cfg, self.style = cfg, style
        self._cache = _LRU(max_bytes)
        self.rasterised = 0
        """Steps rasterised so far (all clips)."""

    @property
    def nbytes(self) -> int:
        return self._cache.nbytes

    @property
    def hits(self) -> int:
        return self._cache.hits

    @property
    def misses(self) -> int:
        return self._cache.misses

    def _entry(self, scene: SceneBatch, s: int) -> _ClipRasters:
        key = scene.clips[s].clip_id
        e = self._cache.get(key)
        if e is None:
            e = _ClipRasters(int(scene.num_steps[s]), self.cfg)
            self._cache.put(key, e)
        return e

    def _fill(self, e: _ClipRasters, scene: SceneBatch, s: int, steps: np.ndarray) -> None:
        need = np.unique(steps[~e.filled[steps]])
        if need.size:
            r = rasterize_steps(scene, s, need, scene.ego_log[s, need], self.cfg, self.style)
            e.data[need] = to_planar(r)
            e.filled[need] = True
            self.rasterised += int(need.size)

    def filled(self, scene: SceneBatch, scene_idx: int) -> np.ndarray | None:
        """(T,) steps of clip ``scene_idx`` rasterised so far (a copy), None if not cached
        (does not count as a cache access)."""
        e = self._cache._d.get(scene.clips[int(scene_idx)].clip_id)
        return None if e is None else e.filled.copy()

    def clip(self, scene: SceneBatch, scene_idx: int) -> np.ndarray:
        """(T, P, H, W, 4) planar uint8 reference rasters of every step of clip ``scene_idx``
        (T = its own length), rasterising the missing ones."""
        s = int(scene_idx)
        e = self._entry(scene, s)
        self._fill(e, scene, s, np.arange(len(e.filled)))
        return e.data

    def get(self, scene: SceneBatch, scene_idx, steps) -> np.ndarray:
        """(K, P, H, W, 4) planar references for scene indices (K,) (or one int) and steps
        (K,); steps are clamped to each clip's last step. Only these steps are rasterised."""
        scene_idx, steps = _broadcast_idx(scene_idx, steps)
        arrays = {}
        for s in np.unique(scene_idx).tolist():
            e = self._entry(scene, s)
            T = len(e.filled)
            self._fill(e, scene, s, np.clip(steps[scene_idx == s], 0, T - 1))
            arrays[s] = e.data
        return _gather(arrays, scene, scene_idx, steps)

    def clear(self) -> None:
        self._cache.clear()


@runtime_checkable
class BEVProvider(Protocol):
    """Source of reference BEV features for the warp.

    ``reference`` returns features in the provider's storage dtype and layout (classic
    (K, C, H, W) or planar (K, P, H, W, 4), see :func:`to_planar`; :func:`rad2cli.sim.warp.warp`
    takes either and keeps it); ``border_for(dtype)`` (C,) is the stored value of "nothing
    here" (what the warp fills outside the reference view); ``decode`` turns stored
    (warped) features into float32 (..., C, H, W); ``to_chw`` turns them into classic
    (..., C, H, W) in the stored dtype (traces for the viewer).
    """

    config: BEVConfig
    channels: tuple[str, ...]

    def border_for(self, dtype) -> np.ndarray:
        """(C,) stored value that decodes to 0, for features stored as ``dtype``."""
        ...

    def reference(self, scene: SceneBatch, scene_idx, steps) -> np.ndarray:
        """(K, ...) reference features at clip steps (K,) around the logged ego pose."""
        ...

    def decode(self, bev: np.ndarray) -> np.ndarray:
        """Stored features (..., C, H, W) or (..., P, H, W, 4) -> float32 (..., C, H, W)."""
        ...

    def to_chw(self, bev: np.ndarray) -> np.ndarray:
        """Stored features in the provider's layout -> (..., C, H, W), stored dtype."""
        ...


def _provider_planar(bev: np.ndarray, cfg: BEVConfig) -> bool:
    return is_planar(np.shape(bev), len(cfg.channels), cfg.height_px, cfg.width_px)


class RasterProvider:
    """The semantic raster (uint8, module docstring) with a per-clip reference cache;
    references are planar (K, P, H, W, 4) (P = 2 for the 8 default channels: drivable,
    lane_center, lane_boundary, route | vehicle, pedestrian_cyclist, agent_vx, agent_vy)."""

    def __init__(self, cfg: BEVConfig = BEVConfig(), style: RasterStyle = RasterStyle(),
                 cache_bytes: int = 2 << 30):
        self.config = cfg
        self.channels = tuple(cfg.channels)
        self.cache = ReferenceBEV(cfg, style, cache_bytes)

    def border_for(self, dtype=np.uint8) -> np.ndarray:
        return storage_zero(self.channels, dtype)

    def reference(self, scene: SceneBatch, scene_idx, steps) -> np.ndarray:
        return self.cache.get(scene, scene_idx, steps)

    def decode(self, bev: np.ndarray) -> np.ndarray:
        return decode(bev, self.channels, "planar" if _provider_planar(bev, self.config) else "chw")

    def to_chw(self, bev: np.ndarray) -> np.ndarray:
        return to_chw(bev, len(self.channels)) if _provider_planar(bev, self.config) else np.asarray(bev)


META_FILE = "bev.json"
"""Geometry of a precomputed-feature folder (one per folder)."""
_GEOMETRY_KEYS = ("resolution_m", "height_px", "width_px", "ego_row_px", "ego_col_px", "channels")
_DTYPES = ("float32", "float16", "uint8")


def clip_file(folder: str | Path, clip_id: str) -> Path:
    """Path of a clip's precomputed features: ``<folder>/<quoted clip id>.safetensors``."""
    return Path(folder) / f"{quote(str(clip_id), safe='')}.safetensors"


def _meta(cfg: BEVConfig, scale: float, offset: float) -> dict:
    return {"format": "rad2-bev-v1", "resolution_m": float(cfg.resolution_m),
            "height_px": int(cfg.height_px), "width_px": int(cfg.width_px),
            "ego_row_px": float(cfg.ego_row_px), "ego_col_px": float(cfg.ego_col_px),
            "channels": list(cfg.channels), "scale": float(scale), "offset": float(offset)}


def save_precomputed(folder: str | Path, clip_id: str, bev, cfg: BEVConfig, *,
                     scale: float = 1.0, offset: float = 0.0) -> Path:
    """Write a clip's features (T, C, H, W) (float32, float16 or uint8; numpy or torch).

    The folder's ``bev.json`` records the geometry of ``cfg`` and the decoding
    ``float = stored * scale + offset``; it is created on the first write and must match
    on later ones. Returns the file written.
    """
    from safetensors.numpy import save_file

    if hasattr(bev, "detach"):
        bev = bev.detach().cpu().numpy()
    bev = np.ascontiguousarray(bev)
    folder = Path(folder)
    if bev.dtype.name not in _DTYPES:
        raise Rad2InputError(f"BEV dtype {bev.dtype} unsupported, use one of {_DTYPES}", clip=clip_id, field="bev")
    want = (len(cfg.channels), cfg.height_px, cfg.width_px)
    if bev.ndim != 4 or bev.shape[1:] != want:
        raise Rad2InputError(f"BEV shape {bev.shape} is not (T, {want[0]}, {want[1]}, {want[2]})",
                             clip=clip_id, field="bev")
    folder.mkdir(parents=True, exist_ok=True)
    meta = _meta(cfg, scale, offset)
    mpath = folder / META_FILE
    if mpath.exists():
        old = json.loads(mpath.read_text())
        diff = [k for k in meta if old.get(k) != meta[k]]
        if diff:
            raise Rad2InputError(f"geometry differs from the folder's ({diff[0]}: {old.get(diff[0])!r} "
                                 f"vs {meta[diff[0]]!r})", file=mpath, field=diff[0])
    else:
        mpath.write_text(json.dumps(meta, indent=1))
    path = clip_file(folder, clip_id)
    save_file({"bev": bev}, str(path), metadata={"clip_id": str(clip_id)})
    return path


class PrecomputedProvider:
    """Serves precomputed (e.g. learned) BEV features from ``folder``.

    Layout: ``bev.json`` (geometry: resolution_m, height_px, width_px, ego_row_px,
    ego_col_px, channels; optional scale, offset) and one ``<clip id>.safetensors`` per
    clip with tensor ``bev`` of shape (T, C, H, W), T ≥ the clip's steps, dtype float32,
    float16 or uint8; ``bev[t]`` is centred on the logged ego pose at step t. Features are
    returned in their stored dtype; ``decode`` applies ``stored * scale + offset``.
    Files are loaded on first use and kept in an LRU cache of ``cache_bytes``.
    """

    def __init__(self, folder: str | Path, cache_bytes: int = 2 << 30):
        self.folder = Path(folder)
        mpath = self.folder / META_FILE
        if not mpath.is_file():
            raise Rad2InputError("no BEV geometry file in the precomputed-feature folder", file=mpath)
        try:
            meta = json.loads(mpath.read_text())
        except json.JSONDecodeError as e:
            raise Rad2InputError(f"invalid JSON: {e}", file=mpath) from None
        for k in _GEOMETRY_KEYS:
            if k not in meta:
                raise Rad2InputError("missing BEV geometry field", file=mpath, field=k)
        self.config = BEVConfig(resolution_m=float(meta["resolution_m"]), height_px=int(meta["height_px"]),
                                width_px=int(meta["width_px"]), ego_row_px=float(meta["ego_row_px"]),
                                ego_col_px=float(meta["ego_col_px"]), channels=tuple(meta["channels"]))
        self.channels = self.config.channels
        self.scale = float(meta.get("scale", 1.0))
        self.offset = float(meta.get("offset", 0.0))
        if self.scale == 0:
            raise Rad2InputError("scale must be non-zero", file=mpath, field="scale")
        self._cache = _LRU(cache_bytes)

    def border_for(self, dtype) -> np.ndarray:
        """(C,) stored value decoding to 0 for storage ``dtype``."""
        z = -self.offset / self.scale
        if np.dtype(dtype) == np.uint8:
            z = float(np.clip(np.rint(z), 0, 255))
        return np.full(len(self.channels), z)

    def _load(self, scene: SceneBatch, s: int) -> np.ndarray:
        clip_id = scene.clips[s].clip_id
        arr = self._cache.get(clip_id)
        if arr is not None:
            return arr
        from safetensors import SafetensorError
        from safetensors.numpy import load_file

        path = clip_file(self.folder, clip_id)
        if not path.is_file():
            raise Rad2InputError("no precomputed BEV features for this clip", file=path, clip=clip_id, field="bev")
        try:
            tensors = load_file(str(path))
        except (SafetensorError, OSError, ValueError) as e:
            raise Rad2InputError(f"unreadable safetensors file: {e}", file=path, clip=clip_id) from None
        if "bev" not in tensors:
            raise Rad2InputError(f"no tensor 'bev' (has {sorted(tensors)})", file=path, clip=clip_id, field="bev")
        arr = tensors["bev"]
        want = (len(self.channels), self.config.height_px, self.config.width_px)
        if arr.ndim != 4 or arr.shape[1:] != want:
            raise Rad2InputError(f"shape {tuple(arr.shape)} is not (T, {want[0]}, {want[1]}, {want[2]}) "
                                 f"as {META_FILE} says", file=path, clip=clip_id, field="bev")
        if arr.dtype.name not in _DTYPES:
            raise Rad2InputError(f"dtype {arr.dtype} unsupported, use one of {_DTYPES}", file=path,
                                 clip=clip_id, field="bev")
        T = int(scene.num_steps[s])
        if arr.shape[0] < T:
            raise Rad2InputError(f"{arr.shape[0]} steps but the clip has {T}", file=path, clip=clip_id,
                                 field="bev")
        # planar channels-last: the warp's fast path (46 % of memcpy bandwidth for float32
        # here, against 24 % for the classic layout)
        arr = to_planar(np.ascontiguousarray(arr))
        self._cache.put(clip_id, arr)
        return arr

    def reference(self, scene: SceneBatch, scene_idx, steps) -> np.ndarray:
        """(K, P, H, W, 4) planar features in their stored dtype."""
        scene_idx, steps = _broadcast_idx(scene_idx, steps)
        arrays = {int(s): self._load(scene, int(s)) for s in np.unique(scene_idx)}
        dtypes = {a.dtype for a in arrays.values()}
        if len(dtypes) > 1:
            arrays = {s: a.astype(np.float32) for s, a in arrays.items()}  # mixed folder
        return _gather(arrays, scene, scene_idx, steps)

    def decode(self, bev: np.ndarray) -> np.ndarray:
        """Stored (..., C, H, W) (or planar (..., P, H, W, 4)) -> float32 (..., C, H, W)."""
        if _provider_planar(bev, self.config):
            C = len(self.channels)
            return _decode_planar(bev, np.full(C, self.scale), np.full(C, self.offset))
        out = np.asarray(bev).astype(np.float32)
        if self.scale != 1.0:
            out *= self.scale
        if self.offset != 0.0:
            out += self.offset
        return out

    def to_chw(self, bev: np.ndarray) -> np.ndarray:
        """Features in the classic (..., C, H, W) layout (planar input is converted)."""
        return to_chw(bev, len(self.channels)) if _provider_planar(bev, self.config) else np.asarray(bev)
