"""The warp: exact cases, frame conventions, and equivalence with rasterising at the pose."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rad2cli.geometry import compose, se2_matrix
from rad2cli.sim.bev import decode, rasterize, to_chw, to_planar
from rad2cli.sim.types import BEV_CHANNELS, BEVConfig
from rad2cli.sim.warp import pixel_matrix, pose_to_pixel_affine, relative_transform, warp

CFG = BEVConfig()
MAP_CHANNELS = ("drivable", "lane_center", "lane_boundary", "route")


def _offsets():
    """Grid of (dx, dy, dyaw°) offsets in the reference frame, both signs, up to 3 m / 10°."""
    return [(dx, dy, th) for dx in (-3.0, -1.3, 1.7, 3.0) for dy in (-3.0, -0.8, 1.1, 3.0) for th in (-10, -4, 5, 10)]


def _inside_reference(M: np.ndarray) -> np.ndarray:
    """(H, W) pixels of the warped view whose whole bilinear footprint lies inside the reference
    view, less 2 px: the margin that covers what the reference never saw."""
    ones = np.ones((1, 1, CFG.height_px, CFG.width_px), np.float32)
    seen = warp(ones, M, BEVConfig(channels=("ones",)), rotate_vectors=False)[0, 0] > 0.999
    return cv2.erode(seen.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0


def test_relative_transform_convention():
    ref = np.array([[10.0, 5.0, 0.3]])
    pose = compose(ref, np.array([2.0, -1.0, 0.1]))
    M = relative_transform(pose, ref)[0]
    # A point known in the reference frame, mapped by M, equals the same world point in the simulated frame.
    q_ref = np.array([4.0, 2.0, 1.0])
    world = se2_matrix(ref[0]) @ q_ref
    np.testing.assert_allclose(M @ q_ref, np.linalg.inv(se2_matrix(pose[0])) @ world, atol=1e-12)


def test_pixel_affine_maps_reference_pixels():
    ref = np.zeros(3)
    pose = np.array([2.0, 0.0, 0.0])  # ego moved 2 m forward: things appear 4 px lower (rows grow)
    A = pose_to_pixel_affine(relative_transform(pose[None], ref[None]), CFG)[0]
    np.testing.assert_allclose(A @ np.array([64.0, 50.0, 1.0]), [64.0, 54.0], atol=1e-12)
    K = pixel_matrix(CFG)
    np.testing.assert_allclose(K @ np.array([0.0, 0.0, 1.0]), [CFG.ego_col_px, CFG.ego_row_px, 1.0])
    np.testing.assert_allclose(K @ np.array([1.0, 1.0, 1.0]), [CFG.ego_col_px - 2, CFG.ego_row_px - 2, 1.0])


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_identity_is_exact(dtype):
    rng = np.random.default_rng(0)
    ref = (rng.random((5, 8, 128, 128)) * 255).astype(dtype)
    out = warp(ref, np.broadcast_to(np.eye(3), (5, 3, 3)), CFG)
    np.testing.assert_array_equal(out, ref)


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_integer_pixel_translation_is_exact(dtype):
    rng = np.random.default_rng(1)
    ref = (rng.random((6, 8, 128, 128)) * 255).astype(dtype)
    # Ego moves (+1.5 m, -2 m): the view shifts 3 px down and 4 px left... per env different multiples.
    shifts = np.array([[1.5, -2.0], [0.5, 0.0], [-1.0, 3.0], [0.0, 0.5], [4.0, 4.0], [-2.5, -0.5]])
    pose = np.concatenate([shifts, np.zeros((6, 1))], 1)
    out = warp(ref, relative_transform(pose, np.zeros((6, 3))), CFG)
    zero = np.array([0] * 6 + [128, 128] if dtype == np.uint8 else [0] * 8, dtype)[:, None, None]
    for b, (dx, dy) in enumerate(shifts):
        dr, dc = int(round(dx / 0.5)), int(round(dy / 0.5))  # rows grow as x shrinks; cols grow as y shrinks
        expect = np.broadcast_to(zero, ref.shape[1:]).copy()
        H, W = 128, 128
        src = ref[b, :, max(0, -dr):H - max(0, dr), max(0, -dc):W - max(0, dc)]
        expect[:, max(0, dr):H - max(0, -dr), max(0, dc):W - max(0, -dc)] = src
        np.testing.assert_array_equal(out[b], expect)


def test_uint8_and_float32_agree():
    rng = np.random.default_rng(2)
    u8 = (rng.random((4, 8, 128, 128)) * 255).astype(np.uint8)
    u8 = cv2.GaussianBlur(u8.reshape(32, 128, 128).transpose(1, 2, 0), (7, 7), 2).transpose(2, 0, 1).reshape(u8.shape)
    pose = np.array([[1.3, -0.7, 0.1], [-2.9, 2.2, -0.17], [0.2, 0.1, 0.02], [3.0, 3.0, 0.17]])
    M = relative_transform(pose, np.zeros((4, 3)))
    a = decode(warp(u8, M, CFG))
    b = warp(decode(u8), M, CFG)
    assert np.abs(a[:, :6] - b[:, :6]).max() <= 1.5 / 255
    assert np.abs(a[:, 6:] - b[:, 6:]).max() <= 0.5  # 0.25 m/s codes, rounding twice


def test_unbatched_and_batched_and_thread_counts_agree():
    rng = np.random.default_rng(3)
    ref = (rng.random((9, 8, 128, 128)) * 255).astype(np.uint8)
    pose = np.stack([rng.uniform(-3, 3, 9), rng.uniform(-3, 3, 9), rng.uniform(-0.2, 0.2, 9)], -1)
    M = relative_transform(pose, np.zeros((9, 3)))
    full = warp(ref, M, CFG, threads=2)
    np.testing.assert_array_equal(full, warp(ref, M, CFG, threads=1))
    np.testing.assert_array_equal(full[4:5], warp(ref[4:5], M[4:5], CFG))
    odd = warp(ref[:, :5], M, BEVConfig(channels=BEV_CHANNELS[:5]))  # a 1-channel remainder chunk
    np.testing.assert_array_equal(odd, full[:, :5])
    six = warp(ref[:, :6], M, BEVConfig(channels=BEV_CHANNELS[:6]))  # a 2-channel remainder chunk
    np.testing.assert_array_equal(six, full[:, :6])
    # a list of per-environment rows (views into a cache) warps as the stacked batch, both layouts
    np.testing.assert_array_equal(warp(list(ref), M, CFG), full)
    planar = to_planar(ref)
    np.testing.assert_array_equal(warp([planar[b] for b in range(9)], M, CFG), warp(planar, M, CFG))


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_planar_matches_classic(dtype):
    """The planar layout (what RasterProvider stores) warps to the classic result, velocity
    rotation included, for any thread count and channel count: exactly for uint8; float32
    to float rounding (classic float32 uses OpenCV's 1-channel kernel, planar its 4-channel
    one)."""
    rng = np.random.default_rng(5)
    B = 9
    ref = (rng.random((B, 8, 128, 128)) * 255).astype(dtype)
    blur = cv2.GaussianBlur(ref.reshape(B * 8, 128, 128).transpose(1, 2, 0), (5, 5), 1.5)
    ref = np.ascontiguousarray(blur.transpose(2, 0, 1).reshape(ref.shape))
    pose = np.stack([rng.uniform(-3, 3, B), rng.uniform(-3, 3, B), rng.uniform(-0.2, 0.2, B)], -1)
    pose[3] = 0.0  # identity
    pose[4, 2] = 1e-4  # rotation too small to change a uint8 code
    M = relative_transform(pose, np.zeros((B, 3)))
    classic = warp(ref, M, CFG)
    planar = warp(to_planar(ref), M, CFG)
    assert planar.shape == (B, 2, 128, 128, 4) and planar.dtype == dtype
    same = np.testing.assert_array_equal if dtype == np.uint8 else \
        (lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-3))
    same(to_chw(planar, 8), classic)
    np.testing.assert_array_equal(warp(to_planar(ref), M, CFG, threads=1), planar)
    np.testing.assert_array_equal(warp(to_planar(ref[5:6]), M[5:6], CFG), planar[5:6])
    np.testing.assert_array_equal(planar[3], to_planar(ref[3]))  # identity is exact
    same(decode(planar), decode(classic))
    if dtype == np.uint8:  # the rotation changed velocity codes (and only those, beyond the geometry)
        plain = warp(ref, M, CFG, rotate_vectors=False)
        assert np.any(classic[:, 6:] != plain[:, 6:]) and np.array_equal(classic[:, :6], plain[:, :6])
        np.testing.assert_array_equal(to_chw(warp(to_planar(ref), M, CFG, rotate_vectors=False), 8), plain)
    for C in (5, 6, 3):  # a partial last plane
        cfg = BEVConfig(channels=BEV_CHANNELS[:C])
        same(to_chw(warp(to_planar(ref[:, :C]), M, cfg), C), classic[:, :C])
    # velocity pair split across planes (channel order is the config's)
    order = (0, 1, 2, 6, 3, 4, 5, 7)
    cfg = BEVConfig(channels=tuple(BEV_CHANNELS[k] for k in order))
    got = to_chw(warp(to_planar(ref[:, order]), M, cfg), 8)
    same(got, classic[:, order])
    with pytest.raises(ValueError, match="planes"):
        warp(to_planar(ref[:, :4]), M, CFG)


def test_outside_reference_uses_border_values():
    ref = np.full((1, 8, 128, 128), 200, np.uint8)
    out = warp(ref, relative_transform(np.array([[40.0, 0.0, 0.0]]), np.zeros((1, 3))), CFG)
    assert np.all(out[0, :6, :40] == 0) and np.all(out[0, 6:, :40] == 128)  # 40 m ahead: top rows unseen
    assert np.all(out[0, :, 110:] == 200)
    planar = warp(to_planar(ref), relative_transform(np.array([[40.0, 0.0, 0.0]]), np.zeros((1, 3))), CFG)
    np.testing.assert_array_equal(to_chw(planar, 8), out)


@pytest.mark.parametrize("step", [10, 30])
def test_warp_matches_raster_at_offset_pose(road_scene, step):
    """The acceptance test: warping B_ref to an offset pose ≈ rasterising at that pose.

    Occupied = decoded value > 0.5. The occupied pixels of the raster (any occupancy channel)
    and each map channel must reach IoU ≥ 0.9 at every offset; agent
    boxes are only 4-10 px across (pedestrians 3 px), where one pixel of resampling blur at
    the outline is a large share of the area, so vehicles need ≥ 0.9 over the whole grid
    (≥ 0.85 at each offset) and pedestrians/cyclists ≥ 0.85 over the grid (≥ 0.6 each),
    with their centres within half a pixel.
    """
    ref_pose = road_scene.ego_log[0, step]
    ref = rasterize(road_scene, 0, step, ref_pose, CFG)
    offs = _offsets()
    poses = compose(ref_pose[None], np.array([[dx, dy, np.deg2rad(th)] for dx, dy, th in offs]))
    M = relative_transform(poses, np.broadcast_to(ref_pose, poses.shape))
    warped = decode(warp(np.broadcast_to(ref, (len(offs),) + ref.shape), M, CFG))
    inter = {c: 0 for c in BEV_CHANNELS[:6]}
    union = dict(inter)
    for k in range(len(offs)):
        direct = decode(rasterize(road_scene, 0, step, poses[k], CFG))
        keep = _inside_reference(M[k : k + 1])
        # the measure: occupied pixels of the raster (any occupancy channel), IoU >= 0.9
        a, b = (warped[k, :6] > 0.5).any(0) & keep, (direct[:6] > 0.5).any(0) & keep
        assert (a & b).sum() / (a | b).sum() >= 0.9, ("occupied", offs[k])
        for ci, name in enumerate(BEV_CHANNELS[:6]):
            a, b = (warped[k, ci] > 0.5) & keep, (direct[ci] > 0.5) & keep
            i, u = int((a & b).sum()), int((a | b).sum())
            if u == 0:
                continue
            inter[name] += i
            union[name] += u
            iou = i / u
            floor = 0.9 if name in MAP_CHANNELS else 0.85 if name == "vehicle" else 0.6
            assert iou >= floor, (name, offs[k], iou)
        # Velocity: rotated into the simulated frame, equal where both rasters are fully inside a box.
        inside = (warped[k, 4] > 0.99) & (direct[4] > 0.99) & keep
        for ci in (6, 7):
            assert np.median(np.abs(warped[k, ci] - direct[ci])[inside]) <= 0.25, offs[k]
        # Each pedestrian/cyclist blob's centre of mass (blobs wholly inside the kept area).
        a, b = warped[k, 5], direct[5]
        n, labels = cv2.connectedComponents(cv2.dilate((a + b > 0).astype(np.uint8), np.ones((3, 3), np.uint8)))
        rc = np.indices(a.shape).reshape(2, -1)
        for lab in range(1, n):
            blob = (labels == lab).ravel()
            if not keep.ravel()[blob].all():
                continue
            ca = rc[:, blob] @ a.ravel()[blob] / a.ravel()[blob].sum()
            cb = rc[:, blob] @ b.ravel()[blob] / b.ravel()[blob].sum()
            assert np.abs(ca - cb).max() < 0.5, (offs[k], ca, cb)
    for name in BEV_CHANNELS[:6]:
        assert union[name] > 0, f"fixture has no {name} content"
        pooled = inter[name] / union[name]
        assert pooled >= (0.9 if name in MAP_CHANNELS + ("vehicle",) else 0.85), (name, pooled)
