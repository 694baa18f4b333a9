"""BEV-Warp: reference features re-aligned to the simulated ego pose (RAD-2 Sec. 3.2).

``B_t = W(B_ref_t, T_t)`` with ``T_t = P_t⁻¹ · P_ref_t`` (the paper's M_t; T here, as M
counts candidates): the logged (reference) ego frame expressed in the simulated ego frame.
A point with reference-frame coordinates q has simulated-frame coordinates ``T · q``.

Frames and conventions:

- poses are world ``(x, y, yaw)``; ego frames are x forward, y left (m);
- pixels are OpenCV ``(u, v) = (col, row)`` with integer values at pixel centres;
  :func:`pixel_matrix` ``K`` maps ego metres to pixels per BEVConfig:
  ``u = ego_col_px - y / res``, ``v = ego_row_px - x / res``;
- :func:`pose_to_pixel_affine` is ``K · T · K⁻¹``: it maps a reference-view pixel to the
  simulated-view pixel showing the same world point. The warp samples the reference at
  the inverse of that map for every output pixel (bilinear), so the warped view equals a
  raster drawn at the simulated pose, up to resampling and what lies outside the
  reference view (filled with per-channel border values: the stored "zero").

Vector-valued channel pairs (the raster's ego-frame agent velocity) are also rotated by
T's yaw, since moving pixels does not turn the vectors they hold.

Layouts (:func:`warp` returns the layout it is given):

- classic ``(B, C, H, W)`` (e.g. float32 learned features);
- planar ``(B, P, H, W, 4)``, P = ⌈C/4⌉ (:func:`rad2cli.sim.bev.to_planar`): plane p holds
  channels 4p..4p+3 channels-last, so each plane is a contiguous 4-channel image that
  ``cv2.warpAffine`` reads and writes in place (OpenCV's 4-channel kernels cost about as
  much as one plane). This is what :class:`~rad2cli.sim.bev.RasterProvider` stores.

Implementation: ``cv2.warpAffine`` per plane (planar; classic merges 4 channels into a
4-channel image per warp and splits it back), the batch split across a 2-thread pool
(OpenCV releases the GIL; it is set to one internal thread so the pool does not
oversubscribe the cores). The velocity rotation is two ``cv2.addWeighted`` passes on the
pair's planes (planar: the plane holding them is warped to scratch, split, rotated and
merged into the output, ~1/6 of a planar warp), skipped where it cannot change a uint8
code (|yaw| below ~0.2°).
"""

from __future__ import annotations

import cv2
import numpy as np

from rad2cli.geometry import relative_pose, se2_matrix
from rad2cli.sim.bev_codec import PLANE, VELOCITY_CHANNELS, num_planes, storage_zero
from rad2cli.sim.parallel import parallel_range
from rad2cli.sim.types import BEVConfig

_FLAGS = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
_BORDER = cv2.BORDER_CONSTANT
LAYOUTS = ("chw", "planar")


def relative_transform(pose: np.ndarray, ref_pose: np.ndarray) -> np.ndarray:
    """``T = P⁻¹ · P_ref`` (B, 3, 3): the reference frame in the simulated frame.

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


def pose_to_pixel_affine(T: np.ndarray, cfg: BEVConfig) -> np.ndarray:
    """Metric relative transforms T (B, 3, 3) -> pixel affines (B, 2, 3), ``K · T · K⁻¹``.

    Maps a reference-view pixel (u, v, 1) to the simulated-view pixel of the same world
    point (OpenCV's forward ``warpAffine`` matrix).
    """
    T = np.asarray(T, np.float64).reshape(-1, 3, 3)
    return (pixel_matrix(cfg) @ T @ _pixel_inverse(cfg))[:, :2]


def _inverse_se2(T: np.ndarray) -> np.ndarray:
    R = T[:, :2, :2]
    Rt = np.swapaxes(R, 1, 2)
    out = np.zeros_like(T)
    out[:, :2, :2] = Rt
    out[:, :2, 2] = -(Rt @ T[:, :2, 2:3])[..., 0]
    out[:, 2, 2] = 1.0
    return out


def _chunks(C: int) -> list[tuple[int, int]]:
    return [(c0, min(c0 + 4, C)) for c0 in range(0, C, 4)]


def _vector_pairs(cfg: BEVConfig) -> tuple[tuple[int, int], ...]:
    ch = tuple(cfg.channels)
    if all(c in ch for c in VELOCITY_CHANNELS):
        return ((ch.index(VELOCITY_CHANNELS[0]), ch.index(VELOCITY_CHANNELS[1])),)
    return ()


def _rotation_needed(c: np.ndarray, s: np.ndarray, dtype, zs: list[float]) -> np.ndarray:
    """(B,) whether rotating by (c, s) can change a stored value. uint8: the change of a code
    u is ``(c-1)(u-z) - s(v-z)``, below half a code (so rounding undoes it) when
    ``(1 - c + |s|) · max|u - z| < 0.5``; float: any rotation above 1e-9 rad."""
    if np.dtype(dtype) != np.uint8 or not zs:
        return np.abs(s) > 1e-9
    span = max(max(z, 255.0 - z) for z in zs)
    return (np.abs(s) > 1e-9) & ((1.0 - c + np.abs(s)) * span >= 0.49)


def _rotate_pair(vi, vj, di, dj, z: float, c: float, s: float) -> None:
    """(di, dj) = (vi, vj) rotated by (c, s) about code z (H, W planes; di, dj distinct from
    vi, vj): ``vi' = c·vi - s·vj + z(1 - c + s)``, ``vj' = s·vi + c·vj + z(1 - s - c)``; one
    saturating OpenCV pass per plane."""
    cv2.addWeighted(vi, c, vj, -s, z * (1.0 - c + s), dst=di)
    cv2.addWeighted(vi, s, vj, c, z * (1.0 - s - c), dst=dj)


def _warp_chw_range(ref, out, A, cs, rot, identity, border, pairs, lo, hi):
    """Classic layout: warp environments lo..hi-1 (runs in a pool thread). Groups of 4
    channels are merged into one 4-channel image per warp (OpenCV's 4-channel kernel costs
    little more than its 1-channel one) and split into the output planes."""
    C, H, W = ref.shape[1:]
    dsize = (W, H)
    rot_ch = {k for p in pairs for k in p}
    tmp = {k: np.empty((H, W), ref.dtype) for k in rot_ch}
    bvals = [float(v) for v in border]
    chunks = [(c0, c1, tuple(bvals[c0:c1]) + (0.0,) * (4 - (c1 - c0))) for c0, c1 in _chunks(C)]
    hwc = np.empty((H, W, 4), ref.dtype)
    for b in range(lo, hi):
        if identity[b]:
            out[b] = ref[b]
            continue
        a, rb, ob, rotb = A[b], ref[b], out[b], rot[b]
        dst = [tmp[k] if rotb and k in rot_ch else ob[k] for k in range(C)]
        for c0, c1, bv in chunks:
            n = c1 - c0
            if n == 1:
                cv2.warpAffine(rb[c0], a, dsize, dst[c0], _FLAGS, _BORDER, bv)
                continue
            planes = [rb[k] for k in range(c0, c1)]
            planes += [planes[-1]] * (4 - n)  # 2/3-channel kernels are slower than 4
            cv2.warpAffine(cv2.merge(planes), a, dsize, hwc, _FLAGS, _BORDER, bv)
            if n == 4:
                cv2.split(hwc, dst[c0:c1])
            else:
                for k in range(n):
                    dst[c0 + k][...] = hwc[:, :, k]
        if rotb:
            c, s = cs[b]
            for i, j in pairs:
                _rotate_pair(tmp[i], tmp[j], ob[i], ob[j], bvals[i], c, s)


def _warp_planar_range(ref, out, A, cs, rot, identity, bv, pairs, lo, hi):
    """Planar layout (B, P, H, W, 4): warp environments lo..hi-1 (runs in a pool thread).

    pairs: ((plane_i, slot_i), (plane_j, slot_j), z) per vector pair."""
    P, H, W = ref.shape[1:4]
    dsize = (W, H)
    rot_planes = sorted({p for (pi, _), (pj, _), _ in pairs for p in (pi, pj)})
    tmp = {p: np.empty((H, W, PLANE), ref.dtype) for p in rot_planes}
    split = {p: [np.empty((H, W), ref.dtype) for _ in range(PLANE)] for p in rot_planes}
    res = [(np.empty((H, W), ref.dtype), np.empty((H, W), ref.dtype)) for _ in pairs]
    merged = {p: list(split[p]) for p in rot_planes}  # split planes with rotated slots swapped in
    for ((pi, si), (pj, sj), _), (ri, rj) in zip(pairs, res):
        merged[pi][si], merged[pj][sj] = ri, rj
    warp_affine = cv2.warpAffine
    for b in range(lo, hi):
        if identity[b]:
            out[b] = ref[b]
            continue
        a, rb, ob = A[b], ref[b], out[b]
        if not rot[b]:
            for p in range(P):
                warp_affine(rb[p], a, dsize, ob[p], _FLAGS, _BORDER, bv[p])
            continue
        for p in range(P):
            warp_affine(rb[p], a, dsize, tmp[p] if p in tmp else ob[p], _FLAGS, _BORDER, bv[p])
        for p in rot_planes:
            cv2.split(tmp[p], split[p])
        c, s = cs[b]
        for ((pi, si), (pj, sj), z), (ri, rj) in zip(pairs, res):
            _rotate_pair(split[pi][si], split[pj][sj], ri, rj, z, c, s)
        for p in rot_planes:
            cv2.merge(merged[p], ob[p])


class _Rows:
    """B same-shape contiguous arrays seen as one (B, ...) batch: ``shape``, ``ndim``,
    ``dtype`` and ``[b]``, which is all the warp reads (so cached rasters are warped
    where they lie, without copying them into a batch first)."""

    def __init__(self, rows):
        self.rows = rows
        self.dtype = rows[0].dtype
        self.shape = (len(rows),) + rows[0].shape
        self.ndim = len(self.shape)

    def __getitem__(self, b):
        return self.rows[b]


def _batch(ref):
    """``warp``'s input as an indexable batch: a contiguous uint8/float32 (B, ...) array, or
    :class:`_Rows` for a list of per-environment arrays that already are."""
    if isinstance(ref, (list, tuple)) and ref:
        first = ref[0]
        if all(isinstance(r, np.ndarray) and r.shape == first.shape and r.dtype == first.dtype
               and r.dtype in (np.uint8, np.float32) and r.flags.c_contiguous for r in ref):
            return _Rows(list(ref))
    ref = np.asarray(ref)
    if ref.dtype not in (np.uint8, np.float32):
        ref = ref.astype(np.float32)
    return np.ascontiguousarray(ref)


def warp(ref: np.ndarray, T: np.ndarray, cfg: BEVConfig = BEVConfig(), *,
         border: np.ndarray | None = None, rotate_vectors: bool | None = None,
         threads: int = 2, layout: str | None = None) -> np.ndarray:
    """Warp reference features by relative transforms T (B, 3, 3); returns ref's layout.

    ref: classic (B, C, H, W) or planar (B, P, H, W, 4) with P = ⌈C/4⌉ (or a list of the B
    rows, e.g. views into a cache: warped where they lie), C =
    ``len(cfg.channels)`` (module docstring); ``layout`` ("chw" or "planar") overrides the
    default (planar iff ``ref.ndim == 5``). uint8 or float32 (other dtypes are computed in
    float32). T: ``P⁻¹ · P_ref`` per environment (:func:`relative_transform`). border: (C,)
    value filled where the output sees outside the reference view; default the stored zero
    of each raster channel (128 for uint8 velocity, else 0); planar pad slots get 0.
    rotate_vectors: rotate the (agent_vx, agent_vy) channel pair by T's yaw; default True
    when both are in ``cfg.channels`` (and, classic, C matches them). Identity transforms
    return the input exactly. Bilinear; ``threads`` pool threads.
    """
    ref = _batch(ref)
    if layout is None:
        layout = "planar" if ref.ndim == 5 else "chw"
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, not {layout!r}")
    planar = layout == "planar"
    if planar:
        if ref.ndim != 5 or ref.shape[-1] != PLANE:
            raise ValueError(f"planar features must be (B, P, H, W, {PLANE}), not {ref.shape}")
        B, P, H, W = ref.shape[:4]
        C = len(cfg.channels) if border is None else len(np.atleast_1d(border))
        if num_planes(C) != P:
            raise ValueError(f"{P} planes hold {PLANE * P} channels, but there are {C}")
    else:
        if ref.ndim != 4:
            raise ValueError(f"features must be (B, C, H, W), not {ref.shape}")
        B, C, H, W = ref.shape
    if (H, W) != (cfg.height_px, cfg.width_px):
        raise ValueError(f"features are {H}x{W}, config says {cfg.height_px}x{cfg.width_px}")
    T = np.asarray(T, np.float64).reshape(B, 3, 3)
    border = storage_zero(tuple(cfg.channels), ref.dtype) if border is None else np.asarray(border, np.float64)
    if border.shape != (C,):
        raise ValueError(f"border has shape {border.shape}, expected ({C},)")
    if rotate_vectors is None:
        rotate_vectors = len(cfg.channels) == C
    pairs = _vector_pairs(cfg) if rotate_vectors else ()
    A = pose_to_pixel_affine(_inverse_se2(T), cfg)  # output pixel -> reference pixel
    identity = (np.abs(T - np.eye(3)).reshape(B, -1).max(-1) < 1e-12).tolist()
    c, s = T[:, 0, 0], T[:, 1, 0]  # cos, sin of T's yaw (T is a rigid transform)
    rot = _rotation_needed(c, s, ref.dtype, [float(border[i]) for p in pairs for i in p]).tolist()
    cs = np.stack([c, s], -1).tolist()
    out = np.empty(ref.shape, ref.dtype)
    if planar:
        bvals = np.zeros(P * PLANE)
        bvals[:C] = border
        bv = [tuple(float(v) for v in bvals[PLANE * p: PLANE * (p + 1)]) for p in range(P)]
        pp = tuple(((i // PLANE, i % PLANE), (j // PLANE, j % PLANE), float(border[i])) for i, j in pairs)
        job = lambda lo, hi: _warp_planar_range(ref, out, A, cs, rot, identity, bv, pp, lo, hi)  # noqa: E731
    else:
        job = lambda lo, hi: _warp_chw_range(ref, out, A, cs, rot, identity, border, pairs, lo, hi)  # noqa: E731
    parallel_range(job, B, threads)
    return out
