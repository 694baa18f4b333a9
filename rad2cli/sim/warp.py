"""BEV-Warp: reference features re-aligned to the simulated ego pose (RAD-2 Sec. 3.2).

``B_t = W(B_ref_t, M_t)`` with ``M_t = P_t⁻¹ · P_ref_t``: the logged (reference) ego frame
expressed in the simulated ego frame. A point with reference-frame coordinates q has
simulated-frame coordinates ``M · q``.

Frames and conventions:

- poses are world ``(x, y, yaw)``; ego frames are x forward, y left (m);
- pixels are OpenCV ``(u, v) = (col, row)`` with integer values at pixel centres;
  :func:`pixel_matrix` ``K`` maps ego metres to pixels per BEVConfig:
  ``u = ego_col_px - y / res``, ``v = ego_row_px - x / res``;
- :func:`pose_to_pixel_affine` is ``K · M · K⁻¹``: it maps a reference-view pixel to the
  simulated-view pixel showing the same world point. The warp samples the reference at
  the inverse of that map for every output pixel (bilinear), so the warped view equals a
  raster drawn at the simulated pose, up to resampling and what lies outside the
  reference view (filled with per-channel border values: the stored "zero").

Vector-valued channel pairs (the raster's ego-frame agent velocity) are also rotated by
M's yaw, since moving pixels does not turn the vectors they hold.

Implementation: ``cv2.warpAffine`` on ≤4-channel HWC planes (OpenCV's 4-channel kernels
cost about as much as one plane), batch split across a 2-thread pool (OpenCV releases the
GIL; it is set to one internal thread so the pool does not oversubscribe the cores).
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from rad2cli.geometry import relative_pose, se2_matrix
from rad2cli.sim.bev import VELOCITY_CHANNELS, storage_zero
from rad2cli.sim.types import BEVConfig

_FLAGS = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
_POOL: ThreadPoolExecutor | None = None
_POOL_THREADS = 0


def relative_transform(pose: np.ndarray, ref_pose: np.ndarray) -> np.ndarray:
    """``M = P⁻¹ · P_ref`` (B, 3, 3): the reference frame in the simulated frame.

    pose, ref_pose: (B, 3) world simulated and reference (logged) ego poses.
    """
    return se2_matrix(relative_pose(pose, ref_pose))


def pixel_matrix(cfg: BEVConfig) -> np.ndarray:
    """(3, 3) ``K``: ego-frame metres (x, y, 1) -> pixel (u=col, v=row, 1)."""
    r = 1.0 / cfg.resolution_m
    return np.array([[0.0, -r, cfg.ego_col_px], [-r, 0.0, cfg.ego_row_px], [0.0, 0.0, 1.0]])


def _pixel_inverse(cfg: BEVConfig) -> np.ndarray:
    res = cfg.resolution_m
    return np.array([[0.0, -res, cfg.ego_row_px * res], [-res, 0.0, cfg.ego_col_px * res], [0.0, 0.0, 1.0]])


def pose_to_pixel_affine(M: np.ndarray, cfg: BEVConfig) -> np.ndarray:
    """Metric relative transforms M (B, 3, 3) -> pixel affines (B, 2, 3), ``K · M · K⁻¹``.

    Maps a reference-view pixel (u, v, 1) to the simulated-view pixel of the same world
    point (OpenCV's forward ``warpAffine`` matrix).
    """
    M = np.asarray(M, np.float64).reshape(-1, 3, 3)
    return (pixel_matrix(cfg) @ M @ _pixel_inverse(cfg))[:, :2]


def _inverse_se2(M: np.ndarray) -> np.ndarray:
    R = M[:, :2, :2]
    Rt = np.swapaxes(R, 1, 2)
    out = np.zeros_like(M)
    out[:, :2, :2] = Rt
    out[:, :2, 2] = -(Rt @ M[:, :2, 2:3])[..., 0]
    out[:, 2, 2] = 1.0
    return out


def _pool(threads: int) -> ThreadPoolExecutor:
    global _POOL, _POOL_THREADS
    if _POOL is None or _POOL_THREADS != threads:
        if _POOL is not None:
            _POOL.shutdown(wait=True)
        _POOL = ThreadPoolExecutor(threads, thread_name_prefix="bev-warp", initializer=cv2.setNumThreads,
                                   initargs=(1,))
        _POOL_THREADS = threads
    return _POOL


def _chunks(C: int) -> list[tuple[int, int]]:
    return [(c0, min(c0 + 4, C)) for c0 in range(0, C, 4)]


def _vector_pairs(cfg: BEVConfig) -> tuple[tuple[int, int], ...]:
    ch = tuple(cfg.channels)
    if all(c in ch for c in VELOCITY_CHANNELS):
        return ((ch.index(VELOCITY_CHANNELS[0]), ch.index(VELOCITY_CHANNELS[1])),)
    return ()


def _rotate_pair(vi: np.ndarray, vj: np.ndarray, z: float, c: float, s: float, tmp: np.ndarray) -> None:
    """Rotate the vector field (vi, vj) (H, W planes, in place) by (c, s) about code z.

    ``vi' = c·vi - s·vj + z(1 - c + s)``, ``vj' = s·vi + c·vj + z(1 - s - c)``; one
    saturating OpenCV pass per plane.
    """
    cv2.addWeighted(vi, c, vj, -s, z * (1.0 - c + s), dst=tmp)
    cv2.addWeighted(vi, s, vj, c, z * (1.0 - s - c), dst=vj)
    vi[...] = tmp


def _warp_range(ref, out, A, yaw, identity, border, pairs, lo, hi):
    """Warp environments lo..hi-1 (runs in a pool thread)."""
    C, H, W = ref.shape[1:]
    chunks = _chunks(C)
    tmp = np.empty((H, W), ref.dtype)
    for b in range(lo, hi):
        if identity[b]:
            out[b] = ref[b]
            continue
        for c0, c1 in chunks:
            n = c1 - c0
            bv = tuple(float(v) for v in border[c0:c1]) + (0.0,) * (4 - n)
            if n == 1:
                cv2.warpAffine(ref[b, c0], A[b], (W, H), dst=out[b, c0], flags=_FLAGS,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=bv)
                continue
            planes = [ref[b, k] for k in range(c0, c1)]
            planes += [planes[-1]] * (4 - n)  # 2/3-channel kernels are slower than 4
            hwc = cv2.warpAffine(cv2.merge(planes), A[b], (W, H), flags=_FLAGS,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=bv)
            if n == 4:
                cv2.split(hwc, [out[b, k] for k in range(c0, c1)])
            else:
                for k in range(n):
                    out[b, c0 + k] = hwc[:, :, k]
        c, s = math.cos(yaw[b]), math.sin(yaw[b])
        if abs(s) > 1e-9:
            for i, j in pairs:
                _rotate_pair(out[b, i], out[b, j], float(border[i]), c, s, tmp)


def warp(ref: np.ndarray, M: np.ndarray, cfg: BEVConfig = BEVConfig(), *,
         border: np.ndarray | None = None, rotate_vectors: bool | None = None,
         threads: int = 2) -> np.ndarray:
    """Warp reference features (B, C, H, W) by relative transforms M (B, 3, 3): (B, C, H, W).

    ref: uint8 or float32 (other dtypes are computed in float32). M: ``P⁻¹ · P_ref`` per
    environment (:func:`relative_transform`). border: (C,) value filled where the output
    sees outside the reference view; default the stored zero of each raster channel
    (128 for uint8 velocity, else 0). rotate_vectors: rotate the (agent_vx, agent_vy)
    channel pair by M's yaw; default True when both are in ``cfg.channels``. Identity
    transforms return the input exactly. Bilinear; ``threads`` pool threads.
    """
    ref = np.asarray(ref)
    if ref.dtype not in (np.uint8, np.float32):
        ref = ref.astype(np.float32)
    ref = np.ascontiguousarray(ref)
    B, C, H, W = ref.shape
    if (H, W) != (cfg.height_px, cfg.width_px):
        raise ValueError(f"features are {H}x{W}, config says {cfg.height_px}x{cfg.width_px}")
    M = np.asarray(M, np.float64).reshape(B, 3, 3)
    border = storage_zero(tuple(cfg.channels), ref.dtype) if border is None else np.asarray(border, np.float64)
    if border.shape != (C,):
        raise ValueError(f"border has shape {border.shape}, expected ({C},)")
    if rotate_vectors is None:
        rotate_vectors = len(cfg.channels) == C
    pairs = _vector_pairs(cfg) if rotate_vectors else ()
    A = pose_to_pixel_affine(_inverse_se2(M), cfg)  # output pixel -> reference pixel
    identity = np.abs(M - np.eye(3)).reshape(B, -1).max(-1) < 1e-12
    yaw = np.arctan2(M[:, 1, 0], M[:, 0, 0])
    out = np.empty_like(ref)
    threads = max(1, min(int(threads), B))
    if threads == 1 or B < 4:
        cv2.setNumThreads(1)
        _warp_range(ref, out, A, yaw, identity, border, pairs, 0, B)
        return out
    edges = np.linspace(0, B, threads + 1).astype(int)
    futs = [_pool(threads).submit(_warp_range, ref, out, A, yaw, identity, border, pairs, lo, hi)
            for lo, hi in zip(edges[:-1], edges[1:])]
    for f in futs:
        f.result()
    return out
