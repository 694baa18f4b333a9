"""The BEV storage codec (uint8 occupancy / velocity codes) and the planar layout."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.sim.bev_codec import (
    OCCUPANCY_CHANNELS, VEL_SCALE, VEL_ZERO, VELOCITY_CHANNELS, channel_index, decode, decode_planar, encode,
    is_planar, num_planes, storage_zero, to_chw, to_planar,
)
from rad2cli.sim.types import BEV_CHANNELS, KNOWN_BEV_CHANNELS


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


def test_codes_by_hand():
    """Occupancy u = round(255 f), velocity u = 128 + round(4 v) clipped to 0..255; decode
    inverts them (u / 255, (u − 128) / 4)."""
    assert VEL_ZERO == 128 and VEL_SCALE == 4.0 and VELOCITY_CHANNELS == ("agent_vx", "agent_vy")
    assert "signal_stop" in OCCUPANCY_CHANNELS and not set(VELOCITY_CHANNELS) & set(OCCUPANCY_CHANNELS)
    assert set(OCCUPANCY_CHANNELS) | set(VELOCITY_CHANNELS) == set(KNOWN_BEV_CHANNELS)
    f = np.zeros((8, 1, 4), np.float32)
    f[0, 0] = [0.0, 0.2, 1.0, 1.7]  # 1.7: clipped to 255
    f[6, 0] = [1.0, -1.3, -40.0, 0.0]
    f[7, 0] = [0.25, 31.75, 32.0, -0.1]
    u = encode(f)
    assert u.dtype == np.uint8
    assert u[0, 0].tolist() == [0, 51, 255, 255]
    assert u[6, 0].tolist() == [132, 123, 0, 128]  # 128 − 5.2 → 123; −40 m/s clipped to 0
    assert u[7, 0].tolist() == [129, 255, 255, 128]
    d = decode(u)
    assert d[0, 0].tolist() == pytest.approx([0.0, 0.2, 1.0, 1.0], abs=1e-7)
    assert d[6, 0].tolist() == [1.0, -1.25, -32.0, 0.0] and d[7, 0].tolist() == [0.25, 31.75, 31.75, 0.0]


def test_storage_zero_and_channel_index():
    ch = ("drivable", "agent_vy", "route")
    assert storage_zero(ch).tolist() == [0, 128, 0] and storage_zero(ch, np.float32).tolist() == [0, 0, 0]
    assert decode(storage_zero(ch).astype(np.uint8)[:, None, None], ch).ravel().tolist() == [0.0, 0.0, 0.0]
    assert channel_index(ch) == {"drivable": 0, "agent_vy": 1, "route": 2}


def test_num_planes_and_layout_detection():
    assert [num_planes(c) for c in (1, 4, 5, 8, 9)] == [1, 1, 2, 2, 3]
    assert is_planar((3, 2, 128, 128, 4), 8) and not is_planar((3, 8, 128, 128), 8)
    assert not is_planar((2, 128, 128, 3), 8)  # not 4 slots
    assert not is_planar((3, 128, 128, 4), 8)  # 3 planes do not hold 8 channels
    # (2, 8, 4, 4) fits classic 8 × 4 × 4 and planar 2 planes of 8 × 4: classic unless H, W say
    assert not is_planar((2, 8, 4, 4), 8) and not is_planar((2, 8, 4, 4), 8, 4, 4)
    assert is_planar((2, 8, 4, 4), 8, 8, 4)


def test_decode_planar_paths_agree():
    """The OpenCV path (uint8, float32; items split across threads) and the fallback for
    other dtypes give stored · scale + offset per channel."""
    rng = np.random.default_rng(1)
    C = 6
    scale = np.array([0.5, 0.5, 2.0, 1.0, 1.0, 0.25], np.float32)
    offset = np.array([0.0, 0.0, -1.0, 3.0, 3.0, 0.0], np.float32)
    x = rng.integers(0, 256, (5, C, 6, 7)).astype(np.uint8)
    want = x.astype(np.float32) * scale[:, None, None] + offset[:, None, None]
    for dtype in (np.uint8, np.float32, np.uint16):
        got = decode_planar(to_planar(x.astype(dtype)), scale, offset, threads=2)
        assert got.dtype == np.float32 and got.shape == (5, C, 6, 7)
        np.testing.assert_allclose(got, want, rtol=1e-6, err_msg=str(dtype))
    np.testing.assert_array_equal(decode_planar(to_planar(x), scale, offset, threads=1),
                                  decode_planar(to_planar(x), scale, offset, threads=2))
