"""The per-clip reference raster cache, the raster provider and the precomputed-feature provider."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.sim.bev_codec import decode, to_chw
from rad2cli.sim.bev_providers import (
    META_FILE, BEVProvider, PrecomputedProvider, RasterProvider, ReferenceBEV, _LRU, clip_file, reference_rows,
    save_precomputed,
)
from rad2cli.sim.raster import rasterize, rasterize_steps
from rad2cli.sim.types import BEVConfig

CFG = BEVConfig()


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


def test_lru_evicts_the_least_recently_used_beyond_its_budget():
    lru = _LRU(250)
    lru.put("a", np.zeros(100, np.uint8))
    lru.put("b", np.zeros(100, np.uint8))
    assert lru.get("a") is not None and lru.get("x") is None and (lru.hits, lru.misses) == (1, 1)
    lru.put("c", np.zeros(100, np.uint8))  # 300 > 250: b, not the just-read a, goes
    assert list(lru._d) == ["a", "c"] and lru.nbytes == 200
    lru.put("big", np.zeros(1000, np.uint8))  # over budget alone: kept, as the most recent
    assert list(lru._d) == ["big"] and lru.nbytes == 1000
    lru.clear()
    assert lru.nbytes == 0 and lru.get("big") is None


def test_clip_file_quotes_the_clip_id(tmp_path):
    assert clip_file(tmp_path, "a/b c:1").name == "a%2Fb%20c%3A1.safetensors"
    assert clip_file(tmp_path, "a/b c:1").parent == tmp_path


def test_precomputed_border_and_bad_folders(tmp_path):
    """border_for: the stored value decoding to 0, −offset / scale (uint8: rounded, clipped);
    a zero scale, invalid JSON and an unsupported dtype are one-line input errors."""
    import torch

    cfg = BEVConfig(channels=("a", "b"), height_px=4, width_px=4, ego_row_px=2.0, ego_col_px=2.0)
    path = save_precomputed(tmp_path, "c", torch.zeros(3, 2, 4, 4), cfg, scale=0.5, offset=-1.0)  # torch accepted
    assert path == clip_file(tmp_path, "c") and (tmp_path / META_FILE).is_file()
    p = PrecomputedProvider(tmp_path)
    assert (p.scale, p.offset) == (0.5, -1.0)
    assert p.border_for(np.float32).tolist() == [2.0, 2.0] and p.border_for(np.uint8).tolist() == [2.0, 2.0]
    meta = json.loads((tmp_path / META_FILE).read_text())
    (tmp_path / META_FILE).write_text(json.dumps({**meta, "offset": 10.0, "scale": 1.0}))
    assert PrecomputedProvider(tmp_path).border_for(np.uint8).tolist() == [0.0, 0.0]  # −10 clipped
    (tmp_path / META_FILE).write_text(json.dumps({**meta, "scale": 0.0}))
    with pytest.raises(Rad2InputError, match="field scale"):
        PrecomputedProvider(tmp_path)
    (tmp_path / META_FILE).write_text("{")
    with pytest.raises(Rad2InputError, match="invalid JSON"):
        PrecomputedProvider(tmp_path)
    with pytest.raises(Rad2InputError, match="int32 unsupported.*field bev"):
        save_precomputed(tmp_path / "other", "c", np.zeros((3, 2, 4, 4), np.int32), cfg)
