"""The rasterising job (RasterJob): pixel coordinates by hand, and the map culling it does
before drawing."""

from __future__ import annotations

import numpy as np

from rad2cli.sim import raster, raster_draw
from rad2cli.sim.raster import prepare_clip
from rad2cli.sim.types import BEVConfig
from raster_cases import random_samples

CFG = BEVConfig()


def test_culling_skips_most_of_the_map(town):
    """White box: what the batch hands OpenCV is much less than the whole map, so the
    pixel equality of tests/sim/test_raster.py is tested with culling at work."""
    rng = np.random.default_rng(1)
    s, t, poses = random_samples(town, rng, 6)
    cms = [prepare_clip(town, int(i), CFG) for i in s]
    job = raster_draw.RasterJob(town, CFG, raster.RasterStyle(), dict(zip(s.tolist(), cms)),
                                 {c: i for i, c in enumerate(CFG.channels)}, np.arange(6), s, t, poses, None)
    draws = job._map_draws(cms, np.cos(poses[:, 2]), np.sin(poses[:, 2]), poses, 512, 512)
    for cm, per in zip(cms, draws):
        drawn = {fill: sum(len(p) for layers in per.values() for f, _, pieces in layers if f == fill for p in pieces)
                 for fill in (True, False)}
        assert 0 < drawn[True] < 0.5 * len(cm.fill)  # polygon vertices that cannot change a pixel dropped
        assert 0 < drawn[False] < 0.5 * len(cm.rec)  # line points of segments far off the view skipped


def _job(scene, cfg=CFG, out=None, style=raster.RasterStyle()):
    ci = {c: i for i, c in enumerate(cfg.channels)}
    return raster_draw.RasterJob(scene, cfg, style, {}, ci, np.arange(1), np.zeros(1, np.int64), np.zeros(1, np.int64),
                                 np.zeros((1, 3)), out)


def test_pixel_coordinates_by_hand(road_scene):
    """Ego-frame (x, y) is at col = ego_col − y / res, row = ego_row − x / res, in 1/16 px;
    on a canvas F times finer at (u + 0.5) F − 0.5."""
    job = _job(road_scene)
    one = lambda a: np.array([a], float)  # noqa: E731
    pts = np.array([[10.0, 2.0], [0.0, 0.0], [-3.0, -1.25]])
    px = job._to_px(pts, one(1.0), one(0.0), one(0.0), one(0.0), 1)
    assert px.dtype == np.int32
    assert px.tolist() == [[60 * 16, 76 * 16], [64 * 16, 96 * 16], [int(66.5 * 16), 102 * 16]]
    fine = job._to_px(pts[:1], one(1.0), one(0.0), one(0.0), one(0.0), 4)
    assert fine.tolist() == [[int(((60 + 0.5) * 4 - 0.5) * 16), int(((76 + 0.5) * 4 - 0.5) * 16)]]
    # from (1, 1) facing +y, world (1, 11) is 10 m ahead and (−1, 1) 2 m to the left
    c, s = np.cos(np.pi / 2), np.sin(np.pi / 2)
    px = job._to_px(np.array([[1.0, 11.0], [-1.0, 1.0]]), one(c), one(s), one(1.0), one(1.0), 1)
    assert px.tolist() == [[64 * 16, 76 * 16], [60 * 16, 96 * 16]]


def test_velocity_index_image_paints_later_agents_on_top(road_scene):
    """Three overlapping hard-edged boxes through one agent-index image and a lookup per
    channel: the codes of drawing them one by one, the last on top; 128 elsewhere."""
    import cv2

    H = W = 32
    cfg = BEVConfig(height_px=H, width_px=W, ego_row_px=16.0, ego_col_px=16.0)
    out = np.zeros((1, len(cfg.channels), H, W), np.uint8)
    job = _job(road_scene, cfg, out)
    vx, vy = cfg.channels.index("agent_vx"), cfg.channels.index("agent_vy")
    out[0, [vx, vy]] = 128
    corners = lambda c0, r0, c1, r1: np.array([[c0, r0], [c1, r0], [c1, r1], [c0, r1]]) * 16  # noqa: E731
    px = np.stack([corners(2, 2, 12, 12), corners(8, 8, 20, 20), corners(10, 4, 14, 24)]).astype(np.int32)
    code = np.array([[130, 120], [140, 110], [150, 100]], np.uint8)
    job._velocity(0, np.zeros((H, W), np.uint8), px, code, [2, 2], [24, 28])
    want = np.full((2, H, W), 128, np.uint8)
    for j in range(3):
        for d in range(2):
            cv2.fillPoly(want[d], [px[j]], int(code[j, d]), cv2.LINE_8, 4)
    np.testing.assert_array_equal(out[0, [vx, vy]], want)
    assert out[0, vx, 5, 5] == 130 and out[0, vx, 15, 15] == 140 and out[0, vx, 10, 12] == 150
    assert out[0, vx, 30, 30] == 128
