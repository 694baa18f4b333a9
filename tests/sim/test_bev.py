"""Raster content, encoding, the reference cache and the precomputed-feature provider."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.sim.bev import (
    BEVProvider, PrecomputedProvider, RasterProvider, ReferenceBEV, clip_file, decode, encode, is_planar,
    RasterStyle, rasterize, rasterize_steps, save_precomputed, storage_zero, to_chw, to_planar,
)
from rad2cli.sim.bev_providers import reference_rows
from rad2cli.sim.types import BEV_CHANNELS, BEVConfig

CFG = BEVConfig()
CH = {c: i for i, c in enumerate(BEV_CHANNELS)}


def pixel(x: float, y: float, cfg: BEVConfig = CFG) -> tuple[int, int]:
    """(row, col) of ego-frame (x, y)."""
    return int(round(cfg.ego_row_px - x / cfg.resolution_m)), int(round(cfg.ego_col_px - y / cfg.resolution_m))


def test_encode_decode_roundtrip():
    rng = np.random.default_rng(0)
    f = np.zeros((8, 4, 4), np.float32)
    f[:6] = rng.random((6, 4, 4))
    f[6:] = rng.uniform(-20, 20, (2, 4, 4))
    back = decode(encode(f))
    assert back.dtype == np.float32 and back.shape == f.shape
    assert np.abs(back[:6] - f[:6]).max() <= 0.5 / 255 + 1e-6
    assert np.abs(back[6:] - f[6:]).max() <= 0.125 + 1e-6
    assert np.all(decode(np.full((8, 1, 1), 128, np.uint8))[6:] == 0)  # velocity background
    assert list(storage_zero(BEV_CHANNELS)) == [0] * 6 + [128, 128]
    assert decode(encode(np.full((8, 1, 1), 100.0, np.float32)))[6, 0, 0] == pytest.approx(31.75)  # clipped


def test_raster_content(road_scene):
    step = 20
    pose = road_scene.ego_log[0, step]  # x = 20 m, y = 0, yaw 0
    bev = decode(rasterize(road_scene, 0, step, pose, CFG))
    assert bev.shape == (8, 128, 128) and bev.dtype == np.float32
    # Road spans y in [-5.25, 5.25]: drivable at the ego, not at y = 10 m.
    assert bev[CH["drivable"]][pixel(5, 0)] == 1.0 and bev[CH["drivable"]][pixel(5, 10)] == 0.0
    # Lane centre at y = 3.5, boundary at y = 1.75, edge at y = -5.25; route along y = 0.
    assert bev[CH["lane_center"]][pixel(10, 3.5)] > 0.9 and bev[CH["lane_center"]][pixel(10, 1.75)] == 0
    assert bev[CH["lane_boundary"]][pixel(10, 1.75)] > 0.9 and bev[CH["lane_boundary"]][pixel(10, -5.25)] > 0.9
    assert bev[CH["route"]][pixel(10, 0)] > 0.9 and bev[CH["route"]][pixel(10, 3.5)] == 0
    # Lead: 25 + 8·2 = 41 m → 21 m ahead at 8 m/s; ego-relative velocity is absolute velocity in the ego frame.
    r, c = pixel(21, 0)
    assert bev[CH["vehicle"], r, c] == 1.0 and bev[CH["pedestrian_cyclist"], r, c] == 0
    assert bev[CH["agent_vx"], r, c] == 8.0 and bev[CH["agent_vy"], r, c] == 0.0
    # Pedestrian at (32, 7 - 2.4) → (12, 4.6), walking -y at 1.2 m/s (quantised to 0.25).
    r, c = pixel(12, 4.6)
    assert bev[CH["pedestrian_cyclist"], r, c] == 1.0 and bev[CH["vehicle"], r, c] == 0
    assert bev[CH["agent_vy"], r, c] == pytest.approx(-1.25)
    # Parked (static) car is a vehicle; no agent at 30 m left.
    assert bev[CH["vehicle"]][pixel(25, -6.8)] == 1.0
    assert bev[CH["vehicle"]][pixel(0, 30)] == 0 and bev[CH["agent_vx"]][pixel(0, 30)] == 0
    # Nothing drawn behind the view's bottom edge wraps around.
    assert bev[CH["vehicle"]].sum() > 0


def test_raster_rotated_pose_rotates_velocity(road_scene):
    step = 20
    pose = road_scene.ego_log[0, step].copy()
    pose[2] = np.pi / 2  # ego facing +y: the lead (world +x at 8 m/s) is to the right, moving -y in ego frame
    bev = decode(rasterize(road_scene, 0, step, pose, CFG))
    r, c = pixel(0, -21)
    assert bev[CH["vehicle"], r, c] == 1.0
    assert bev[CH["agent_vx"], r, c] == 0.0 and bev[CH["agent_vy"], r, c] == -8.0


def test_drivable_without_polygons_buffers_lanes(road_scene):
    pose = road_scene.ego_log[1, 10]
    bev = decode(rasterize(road_scene, 1, 10, pose, CFG))
    d = bev[CH["drivable"]]
    assert d[pixel(5, 0)] == 1.0 and d[pixel(5, 5.0)] > 0.5  # outer lane centre 3.5 + 1.5
    assert d[pixel(5, 7.5)] == 0.0


def test_reference_cache_lru(road_scene):
    ref = ReferenceBEV(CFG, max_bytes=int(1.5 * 60 * 8 * 128 * 128))  # room for one 60-step clip
    a = ref.clip(road_scene, 0)
    assert a.shape == (60, 2, 128, 128, 4) and a.dtype == np.uint8  # planar
    np.testing.assert_array_equal(to_chw(a[7], 8), rasterize(road_scene, 0, 7, road_scene.ego_log[0, 7], CFG))
    assert ref.clip(road_scene, 0) is a and ref.hits == 1 and ref.misses == 1
    got = ref.get(road_scene, np.array([0, 1, 0]), np.array([3, 5, 100]))  # 100 clamps to the last step
    assert got.shape == (3, 2, 128, 128, 4)
    np.testing.assert_array_equal(got[2], a[59])
    assert ref.nbytes == (60 + 8) * 8 * 128 * 128  # clip 1 holds only what was rasterised (8 rows reserved)
    b = ref.clip(road_scene, 1)  # all its 40 steps: 100 rows do not fit, clip 0 goes
    np.testing.assert_array_equal(b[5], got[1])
    assert ref.nbytes == 40 * 8 * 128 * 128
    ref.clip(road_scene, 0)
    assert ref.misses == 3


def test_raster_provider_protocol(road_scene):
    p = RasterProvider(CFG)
    assert isinstance(p, BEVProvider)
    out = p.reference(road_scene, 0, np.array([0, 1]))
    assert out.shape == (2, 2, 128, 128, 4) and out.dtype == np.uint8
    chw = p.to_chw(out)
    assert chw.shape == (2, 8, 128, 128) and chw.dtype == np.uint8
    np.testing.assert_array_equal(chw, rasterize_steps(road_scene, 0, np.array([0, 1]), road_scene.ego_log[0, :2], CFG))
    dec = p.decode(out)
    assert dec.dtype == np.float32 and dec.shape == (2, 8, 128, 128) and dec.flags.c_contiguous
    np.testing.assert_array_equal(dec, decode(chw))
    np.testing.assert_array_equal(p.decode(chw), dec)  # classic input still decodes
    assert list(p.border_for(np.uint8))[-1] == 128
    # the views the warp reads: the same rasters, not copies (shared memory with the cache)
    views = p.reference_views(road_scene, np.array([0, 0, 1]), np.array([1, 0, 1]))
    np.testing.assert_array_equal(np.stack(views), p.reference(road_scene, np.array([0, 0, 1]), np.array([1, 0, 1])))
    assert all(np.shares_memory(v, p.cache._entry(road_scene, s).rows) for v, s in zip(views, (0, 0, 1)))
    assert reference_rows(p, road_scene, np.array([1]), np.array([2]))[0].base is not None  # what observe_at warps


def test_planar_layout_roundtrip():
    rng = np.random.default_rng(4)
    for C in (8, 5, 1):
        x = rng.integers(0, 256, (3, 2, C, 16, 12), dtype=np.uint8)
        p = to_planar(x)
        assert p.shape == (3, 2, -(-C // 4), 16, 12, 4) and p.dtype == np.uint8
        np.testing.assert_array_equal(p[0, 1, 0, :, :, 0], x[0, 1, 0])
        if C == 8:
            np.testing.assert_array_equal(p[2, 0, 1, :, :, 3], x[2, 0, 7])  # channel 7: plane 1, slot 3
        else:
            assert np.all(p[..., -1, :, :, C % 4:] == 0)  # unused slots
        np.testing.assert_array_equal(to_chw(p, C), x)
        assert is_planar(p.shape, C, 16, 12) and not is_planar(x.shape, C, 16, 12)
        f = x.astype(np.float32) * 0.5
        np.testing.assert_array_equal(to_chw(to_planar(f), C), f)
    # decode: planar == classic, whatever the leading dimensions
    x = rng.integers(0, 256, (2, 3, 8, 4, 4), dtype=np.uint8)
    np.testing.assert_array_equal(decode(to_planar(x), layout="planar"), decode(x))
    np.testing.assert_array_equal(decode(to_planar(x[0, 0])), decode(x[0, 0]))
    np.testing.assert_array_equal(decode(x), decode(x, layout="chw"))  # (..., 8, 4, 4) is classic


def test_reference_cache_is_lazy(road_scene):
    ref = ReferenceBEV(CFG)
    got = ref.get(road_scene, np.array([0, 0, 1, 0]), np.array([4, 8, 4, 8]))
    mask = ref.filled(road_scene, 0)
    assert mask.shape == (60,) and np.flatnonzero(mask).tolist() == [4, 8]
    assert np.flatnonzero(ref.filled(road_scene, 1)).tolist() == [4]
    assert ref.rasterised == 3 and ref.nbytes == (8 + 8) * 8 * 128 * 128  # rows for the steps drawn, not the clips
    np.testing.assert_array_equal(to_chw(got[1], 8), rasterize(road_scene, 0, 8, road_scene.ego_log[0, 8], CFG))
    np.testing.assert_array_equal(to_chw(got[2], 8), rasterize(road_scene, 1, 4, road_scene.ego_log[1, 4], CFG))
    ref.get(road_scene, 0, np.array([8, 12, 200]))  # 8 is cached; 200 clamps to step 59
    assert np.flatnonzero(ref.filled(road_scene, 0)).tolist() == [4, 8, 12, 59] and ref.rasterised == 5
    full = ref.clip(road_scene, 0)  # fills the rest
    assert ref.filled(road_scene, 0).all() and ref.rasterised == 5 + 56
    np.testing.assert_array_equal(to_chw(full[30], 8), rasterize(road_scene, 0, 30, road_scene.ego_log[0, 30], CFG))
    np.testing.assert_array_equal(full[8], got[1])
    np.testing.assert_array_equal(full[12], ref.get(road_scene, 0, np.array([12]))[0])  # the dense copy serves gets


def test_a_sparse_cache_holds_more_clips_in_the_same_budget(road_scene):
    """Every 8th step of both clips (13 rasters, 16 rows reserved) fits a 32-row budget that
    one whole 60-step clip would overflow; the rows read back are the rasters of those steps."""
    row = 8 * 128 * 128
    ref = ReferenceBEV(CFG, max_bytes=16 * 2 * row)
    for s, T in ((0, 60), (1, 40)):
        ref.get(road_scene, s, np.arange(0, T, 8))
    assert ref.misses == 2 and ref.nbytes <= 32 * row
    got = ref.get(road_scene, np.array([0, 1]), np.array([56, 32]))
    assert ref.misses == 2 and ref.rasterised == 8 + 5  # both clips still cached, nothing drawn twice
    np.testing.assert_array_equal(to_chw(got[0], 8), rasterize(road_scene, 0, 56, road_scene.ego_log[0, 56], CFG))
    np.testing.assert_array_equal(to_chw(got[1], 8), rasterize(road_scene, 1, 32, road_scene.ego_log[1, 32], CFG))


@pytest.mark.parametrize("dtype", ["float32", "float16", "uint8"])
def test_precomputed_roundtrip(tmp_path, road_scene, dtype):
    cfg = BEVConfig(channels=("f0", "f1", "f2"), height_px=32, width_px=32, ego_row_px=24.0, ego_col_px=16.0)
    feats = {}
    for s, cid in enumerate(road_scene.clip_ids):
        T = int(road_scene.num_steps[s])
        feats[cid] = (np.arange(T * 3 * 32 * 32).reshape(T, 3, 32, 32) % 251).astype(dtype)
        save_precomputed(tmp_path, cid, feats[cid], cfg, scale=0.5 if dtype == "uint8" else 1.0)
    meta = json.loads((tmp_path / "bev.json").read_text())
    assert meta["channels"] == ["f0", "f1", "f2"] and meta["height_px"] == 32
    p = PrecomputedProvider(tmp_path)
    assert isinstance(p, BEVProvider) and p.config == cfg and p.channels == cfg.channels
    planar = p.reference(road_scene, np.array([1, 0]), np.array([4, 9]))
    np.testing.assert_array_equal(np.stack(p.reference_views(road_scene, np.array([1, 0]), np.array([4, 9]))), planar)
    assert planar.dtype == np.dtype(dtype) and planar.shape == (2, 1, 32, 32, 4)  # served planar
    out = p.to_chw(planar)
    assert out.shape == (2, 3, 32, 32)
    np.testing.assert_array_equal(out[0], feats["road_nopoly"][4])
    np.testing.assert_array_equal(out[1], feats["road"][9])
    dec = p.decode(planar)
    assert dec.dtype == np.float32 and dec.shape == (2, 3, 32, 32)
    if dtype == "uint8":
        np.testing.assert_allclose(dec, out.astype(np.float32) * 0.5)
    np.testing.assert_array_equal(p.decode(out), dec)
    np.testing.assert_array_equal(p.to_chw(out), out)


def test_precomputed_errors(tmp_path, road_scene):
    with pytest.raises(Rad2InputError, match="bev.json"):
        PrecomputedProvider(tmp_path)
    cfg = BEVConfig(channels=("a", "b"), height_px=16, width_px=16, ego_row_px=8, ego_col_px=8)
    save_precomputed(tmp_path, "road", np.zeros((60, 2, 16, 16), np.float32), cfg)
    p = PrecomputedProvider(tmp_path)
    with pytest.raises(Rad2InputError) as e:  # no file for the second clip
        p.reference(road_scene, 1, np.array([0]))
    assert "road_nopoly.safetensors" in str(e.value) and "field bev" in str(e.value)
    # Wrong shape on disk (written behind the writer's back).
    from safetensors.numpy import save_file

    save_file({"bev": np.zeros((40, 3, 16, 16), np.float32)}, str(clip_file(tmp_path, "road_nopoly")))
    with pytest.raises(Rad2InputError, match=r"shape \(40, 3, 16, 16\).*field bev"):
        p.reference(road_scene, 1, np.array([0]))
    save_file({"x": np.zeros((40, 2, 16, 16), np.float32)}, str(clip_file(tmp_path, "road_nopoly")))
    with pytest.raises(Rad2InputError, match="no tensor 'bev'"):
        p.reference(road_scene, 1, np.array([0]))
    save_file({"bev": np.zeros((10, 2, 16, 16), np.float32)}, str(clip_file(tmp_path, "road_nopoly")))
    with pytest.raises(Rad2InputError, match="10 steps but the clip has 40"):
        p.reference(road_scene, 1, np.array([0]))
    with pytest.raises(Rad2InputError, match="shape"):
        save_precomputed(tmp_path, "x", np.zeros((5, 3, 16, 16), np.float32), cfg)
    with pytest.raises(Rad2InputError, match="height_px"):
        save_precomputed(tmp_path, "x", np.zeros((5, 2, 8, 16), np.float32),
                         BEVConfig(channels=("a", "b"), height_px=8, width_px=16, ego_row_px=8, ego_col_px=8))
    (tmp_path / "bev.json").write_text(json.dumps({"resolution_m": 0.5}))
    with pytest.raises(Rad2InputError, match="field height_px"):
        PrecomputedProvider(tmp_path)


def _reference_raster(scene, s, t, pose, cfg=CFG, style=RasterStyle()):
    """The direct way (every polyline of the clip on the 4x canvas in 255, one INTER_AREA
    box filter, one fillPoly per agent and velocity channel): what rasterize_steps' culling,
    2x2 halvings and velocity index image must reproduce pixel for pixel."""
    import math

    import cv2

    from rad2cli.geometry import box_corners

    F, res = style.supersample, cfg.resolution_m

    def px(pts, f):
        c, sn = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = pts[..., 0] - pose[0], pts[..., 1] - pose[1]
        lx, ly = c * dx + sn * dy, -sn * dx + c * dy
        p = np.stack([cfg.ego_col_px - ly / res, cfg.ego_row_px - lx / res], -1)
        return np.rint((p if f == 1 else (p + 0.5) * f - 0.5) * 16).astype(np.int32)

    clip = scene.clips[s]
    pl = lambda kinds, n: [np.stack([m.xs, m.ys], -1) for m in clip.map if m.kind in kinds and len(m.xs) >= n]  # noqa: E731
    H, W = cfg.height_px, cfg.width_px
    out = np.zeros((8, H, W), np.uint8)
    out[6:] = 128
    fine = np.zeros((6, H * F, W * F), np.uint8)
    polys, centres = pl(("drivable_area",), 3), pl(("lane_center",), 2)
    if polys:
        cv2.fillPoly(fine[0], [px(p, F) for p in polys], 255, cv2.LINE_8, 4)
    else:
        cv2.polylines(fine[0], [px(p, F) for p in centres], False, 255,
                      int(round(2 * style.lane_half_width_m / res * F)), cv2.LINE_8, 4)
    route = [scene.route[s, :int(scene.route_len[s])]]
    for ch, lst in ((1, centres), (2, pl(("lane_boundary", "road_edge"), 2)), (3, route)):
        cv2.polylines(fine[ch], [px(p, F) for p in lst], False, 255, 3 * F, cv2.LINE_8, 4)
    ap = scene.agent_pose[s, :, t]
    for j in np.flatnonzero(scene.agent_valid[s, :, t]):
        size = np.maximum(scene.agent_size[s, j], style.min_agent_size_m)
        ch = 4 if scene.agent_kind[s, j] in (0, 3) else 5  # vehicle, static | pedestrian, cyclist
        box = box_corners(ap[j, 0], ap[j, 1], ap[j, 2], size[0] - res / F, size[1] - res / F)
        cv2.fillPoly(fine[ch], [px(box, F)], 255, cv2.LINE_8, 4)
        hard = box_corners(ap[j, 0], ap[j, 1], ap[j, 2], size[0] - res, size[1] - res)
        c, sn = math.cos(pose[2]), math.sin(pose[2])
        v = scene.agent_vel[s, j, t]
        for d, val in enumerate((c * v[0] + sn * v[1], -sn * v[0] + c * v[1])):
            cv2.fillPoly(out[6 + d], [px(hard, 1)], int(np.clip(np.rint(128 + 4 * val), 0, 255)), cv2.LINE_8, 4)
    for ch in range(6):
        cv2.resize(fine[ch], (W, H), dst=out[ch], interpolation=cv2.INTER_AREA)
    return out


def test_fast_raster_matches_direct_drawing(road_scene):
    from rad2cli.sim.types import AGENT_KINDS

    assert AGENT_KINDS.index("vehicle") == 0 and AGENT_KINDS.index("static") == 3  # as _reference_raster assumes
    rng = np.random.default_rng(0)
    for s, T in ((0, 60), (1, 40)):
        steps = np.array([0, 7, T - 1, 20])
        poses = road_scene.ego_log[s, steps].copy()
        poses[1] += [3.0, -2.0, 0.7]  # turned: lines leave and re-enter the view, partial boxes
        poses[3] += [rng.uniform(-1, 1), rng.uniform(-1, 1), np.pi]  # facing backwards
        fast = rasterize_steps(road_scene, s, steps, poses, CFG)
        for k in range(len(steps)):
            np.testing.assert_array_equal(fast[k], _reference_raster(road_scene, s, steps[k], poses[k]))
        # split across threads (4+ steps a thread): the same pixels
        many, many_poses = np.tile(steps, 2), np.tile(poses, (2, 1))
        np.testing.assert_array_equal(rasterize_steps(road_scene, s, many, many_poses, CFG, threads=2),
                                      np.concatenate([fast, fast]))
