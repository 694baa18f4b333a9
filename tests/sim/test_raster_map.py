"""A clip's map prepared for rasterising (layers, chunks and their bounding circles) and
the drawing style's defaults, on the hand-built 3-lane road."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rad2cli.sim.raster_canvas import ONE
from rad2cli.sim.raster_map import _CHUNK, RasterStyle, prepare_clip
from rad2cli.sim.types import BEVConfig

CFG = BEVConfig()


def test_style_defaults_are_the_documented_ones():
    s = RasterStyle()
    assert (s.line_width_px, s.route_width_px, s.supersample) == (3, 3, 4)
    assert (s.lane_half_width_m, s.min_agent_size_m, s.signal_half_width_m) == (1.9, 1.5, 1.9)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.supersample = 1


def test_layers_of_a_clip_with_a_drivable_polygon(road_scene):
    cm = prepare_clip(road_scene, 0, CFG)
    assert [(lay.name, lay.fill, lay.thick) for lay in cm.layers] == [
        ("drivable", True, 0), ("lane_center", False, 12), ("lane_boundary", False, 12), ("route", False, 12)]
    # the road polygon: 4 points, one polygon, one chunk; its rows carry the polygon number
    assert cm.fill.shape == (4, 4) and cm.fill_polys == [(0, 0, 4)]
    assert cm.fill_lo.tolist() == [0] and cm.fill_hi.tolist() == [3] and (cm.fill[:, 2] == 0).all()
    np.testing.assert_array_equal(cm.fill[:, :2], [[-60, -5.25], [300, -5.25], [300, 5.25], [-60, 5.25]])
    # lines: 3 lane centres, 2 boundaries + 2 road edges (73 points each), then the route
    R = int(road_scene.route_len[0])
    assert len(cm.rec) == 7 * 73 + R
    np.testing.assert_array_equal(cm.rec[7 * 73:, :2], road_scene.route[0, :R])
    assert (cm.rec[:, 2] == (12 // 2 + 2) * ONE).all()  # culling margin: half the line width + 2 px
    layer, seg = cm.rec[:, 3] // 2, cm.rec[:, 3] % 2
    assert np.bincount(layer.astype(int)).tolist() == [0, 3 * 73, 4 * 73, R]
    ends = np.r_[np.arange(1, 8) * 73, 7 * 73 + R] - 1
    assert (seg[ends] == 0).all() and seg.sum() == len(cm.rec) - 8  # a line's last point starts no segment


def test_chunks_cover_each_line_and_their_circles_hold_them(road_scene):
    cm = prepare_clip(road_scene, 0, CFG)
    first = cm.lo[:9].tolist()  # lane 0: 72 segments in 9 chunks of 8
    assert first == list(range(0, 72, _CHUNK)) and cm.hi[:9].tolist() == list(range(8, 73, _CHUNK))
    assert cm.cont[:9].tolist() == [True] * 8 + [False]
    assert cm.lo[9] == 73  # the next line starts its own chunks
    for lo, hi, c, r in zip(cm.lo, cm.hi, cm.centre, cm.radius):
        d = np.hypot(*(cm.rec[lo:hi + 1, :2] - c).T)
        assert d.max() <= r
    # the lane centres are straight: the circle is the chord's half, about 8 segments of 5 m
    assert cm.radius[0] == pytest.approx(0.5 * 8 * 5.0, abs=1e-5)


def test_without_polygons_the_lanes_are_buffered_and_channels_select_layers(road_scene):
    cm = prepare_clip(road_scene, 1, CFG)
    lay = cm.layers[0]
    # lane-centre lines as wide as two half widths: round(2 · 1.9 / 0.5 · 4) = 30 fine px
    assert (lay.name, lay.fill, lay.thick) == ("drivable", False, 30) and len(cm.fill) == 0 and cm.fill_polys == []
    only = prepare_clip(road_scene, 0, BEVConfig(channels=("route", "vehicle")))
    assert [lay.name for lay in only.layers] == ["route"] and len(only.fill) == 0
    coarse = prepare_clip(road_scene, 0, CFG, RasterStyle(supersample=1, line_width_px=5))
    assert [lay.thick for lay in coarse.layers] == [0, 5, 5, 3]
