"""The batched rasteriser: samples of many clips in one call draw the same pixels as the
direct way, and the culling it relies on (polygon vertices, line segments) changes none."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.sim.raster import rasterize_samples, rasterize_steps
from rad2cli.sim.types import BEVConfig
from raster_cases import random_samples, reference_raster

CFG = BEVConfig()


def test_batch_of_many_clips_matches_direct_drawing(town):
    rng = np.random.default_rng(0)
    s, t, poses = random_samples(town, rng, 10)
    s[3], t[3], poses[3] = s[0], t[0], poses[0]  # a sample twice
    prepared = {}
    fast = rasterize_samples(town, s, t, poses, CFG, prepared=prepared)
    assert fast.shape == (10, 8, 128, 128) and fast.dtype == np.uint8
    assert sorted(prepared) == sorted(set(s.tolist()))  # filled for reuse
    for k in range(len(s)):
        np.testing.assert_array_equal(fast[k], reference_raster(town, int(s[k]), int(t[k]), poses[k]), err_msg=str(k))
    np.testing.assert_array_equal(rasterize_samples(town, s, t, poses, CFG, threads=2, prepared=prepared), fast)
    np.testing.assert_array_equal(fast[3], fast[0])
    # the per-clip entry point draws the same
    sel = s == s[0]
    np.testing.assert_array_equal(rasterize_steps(town, int(s[0]), t[sel], poses[sel], CFG), fast[sel])


def test_empty_batch_and_unknown_channels(town):
    out = rasterize_samples(town, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), CFG)
    assert out.shape == (0, 8, 128, 128)
    with pytest.raises(ValueError, match="unknown"):
        rasterize_samples(town, [0], [0], town.ego_log[0, :1], BEVConfig(channels=("drivable", "sky")))
