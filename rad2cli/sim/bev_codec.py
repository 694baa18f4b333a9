"""BEV raster storage: the uint8 codec and the planar layout.

Storage encoding (uint8, ``(C, H, W)``; one 150-step clip of 8 × 128 × 128 is 19.7 MB):

- occupancy channels (``drivable``, ``lane_center``, ``lane_boundary``, ``route``,
  ``vehicle``, ``pedestrian_cyclist``): 0..255 area coverage, decoded ``u / 255`` → 0..1.
- velocity channels (``agent_vx``, ``agent_vy``: ego-frame m/s of the agent under the
  pixel): ``128 + round(4 v)`` clipped to 0..255, i.e. 0.25 m/s steps within ±31.75 m/s,
  background 128; decoded ``(u - 128) / 4`` m/s (0 m/s off agents).

:func:`encode` / :func:`decode` convert between this and float32. The value that decodes
to 0 (0 for occupancy, 128 for velocity) is what the warp fills outside the reference view
(:func:`storage_zero`).

Layouts: classic ``(..., C, H, W)`` and planar ``(..., P, H, W, 4)``, P = ⌈C/4⌉
(:func:`to_planar`, :func:`to_chw`): plane p is channels 4p..4p+3 channels-last, a
contiguous 4-channel image OpenCV warps without copies. :func:`decode` takes either and
returns float32 (..., C, H, W).
"""

from __future__ import annotations

import cv2
import numpy as np

from rad2cli.sim.parallel import parallel_range
from rad2cli.sim.types import BEV_CHANNELS, KNOWN_BEV_CHANNELS

VELOCITY_CHANNELS = ("agent_vx", "agent_vy")
OCCUPANCY_CHANNELS = tuple(c for c in KNOWN_BEV_CHANNELS if c not in VELOCITY_CHANNELS)
VEL_ZERO = 128
"""uint8 code of 0 m/s."""
VEL_SCALE = 4.0
"""uint8 codes per m/s."""
PLANE = 4
"""Channels per plane of the planar layout (:func:`to_planar`)."""


def channel_index(channels: tuple[str, ...]) -> dict[str, int]:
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


def decode_planar(bev: np.ndarray, scale: np.ndarray, offset: np.ndarray, threads: int = 2) -> np.ndarray:
    """Planar (..., P, H, W, 4) -> float32 (..., C, H, W) ``stored * scale + offset`` with
    per-channel (C,) scale and offset: per item, cv2.split into planes, then one
    ``cv2.addWeighted`` (to float32) per run of channels with equal coefficients; items
    split across the warp's thread pool."""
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
        return decode_planar(bev, scale[:, 0, 0], offset[:, 0, 0])
    scale, offset = _codec(channels)
    out = bev.astype(np.float32)
    out *= scale
    out += offset
    return out


def encode(bev: np.ndarray, channels: tuple[str, ...] = BEV_CHANNELS) -> np.ndarray:
    """float32 raster (..., C, H, W) (occupancy 0..1, velocity m/s) -> uint8 storage."""
    scale, offset = _codec(tuple(channels))
    return np.clip(np.rint((np.asarray(bev, np.float32) - offset) / scale), 0, 255).astype(np.uint8)

