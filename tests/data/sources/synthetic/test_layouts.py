"""Procedural road layouts (``synthetic/layouts``): hand-sized open roads, junctions and an
on-ramp with the elements, crosswalks and stop lines they should hold; on the sample clips,
lane centres inside the drivable area and polylines densely sampled."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from synthetic_geometry import sample_clips

from rad2cli.data.sources.synthetic.layouts import junction, on_ramp, open_road


@pytest.fixture(scope="module")
def clips():
    return sample_clips()


def test_lane_centres_inside_drivable_area(clips):
    for c in clips:
        ox, oy = c.x[c.ego_index, 0], c.y[c.ego_index, 0]  # local origin keeps float32 exact enough
        polys = [np.stack([m.xs - ox, m.ys - oy], axis=1).astype(np.float32) for m in c.map_of_kind("drivable_area")]
        for m in c.map_of_kind("drivable_area"):
            assert np.hypot(m.xs[0] - m.xs[-1], m.ys[0] - m.ys[-1]) > 1e-6  # first point not repeated
        for lane in c.map_of_kind("lane_center"):
            for px, py in zip(lane.xs - ox, lane.ys - oy):
                inside = max(cv2.pointPolygonTest(p, (float(px), float(py)), True) for p in polys)
                assert inside >= -1e-3, f"{c.clip_id}: {lane.element_id} point off the drivable area by {-inside:.3f} m"


def test_polylines_are_densely_sampled(clips):
    for c in clips:
        for m in c.map:
            if m.kind in ("lane_center", "lane_boundary", "road_edge", "route"):
                step = np.hypot(np.diff(m.xs), np.diff(m.ys))
                assert step.max() <= 2.0 + 1e-6 and step.min() > 0.05, (c.clip_id, m.element_id)


def _kinds(layout) -> dict:
    out = {}
    for m in layout.map:
        out[m.kind] = out.get(m.kind, 0) + 1
    return out


def test_open_road_elements_and_crosswalks():
    lay = open_road(np.random.default_rng(0), length_m=200.0, n_fwd=2, n_onc=1, lane_width_m=3.5,
                    speed_limit_mps=13.9, curves=[], parking=True, crosswalk_s=[80.0], spacing_m=1.5)
    assert lay.kind == "straight" and len(lay.roads) == 1 and lay.roads[0].num_lanes == 3
    # three lanes; boundaries between same-direction neighbours and between 1 and 2 alike
    assert _kinds(lay) == {"lane_center": 3, "lane_boundary": 2, "road_edge": 2, "crosswalk": 1, "drivable_area": 1}
    road = lay.roads[0]
    right, left = -5.25 - 1.75 - 2.5, 1.75 + 1.75  # the outer lanes' edges, 2.5 m of parking on the right
    assert lay.parking_d_m == pytest.approx(right + 1.25) and lay.sidewalk_d_m == pytest.approx((right - 1.5, 5.0))
    (cw,) = lay.crosswalks
    assert (cw.s_m, cw.d_lo_m, cw.d_hi_m) == (80.0, pytest.approx(right), pytest.approx(left))
    m = next(e for e in lay.map if e.kind == "crosswalk")
    assert m.xs.size == 5 and (m.xs[0], m.ys[0]) == (m.xs[-1], m.ys[-1])  # a closed outline
    cx, cy = road.to_world(np.array([78.5, 81.5, 81.5, 78.5]), np.array([right, right, left, left]))
    np.testing.assert_allclose(m.xs[:4], cx)  # 3 m wide, edge to edge, centred at s = 80 m
    np.testing.assert_allclose(m.ys[:4], cy)
    lane = next(e for e in lay.map if e.element_id.startswith("lane-0-0"))
    step = np.hypot(np.diff(lane.xs), np.diff(lane.ys))
    assert step[:-1] == pytest.approx(1.5) and lane.xs.size == 135  # 200 m every 1.5 m, and its end
    curved = open_road(np.random.default_rng(0), length_m=200.0, n_fwd=1, n_onc=0, lane_width_m=3.5,
                       speed_limit_mps=13.9, curves=[(20.0, 20.0, 50.0, 1 / 100.0)], parking=False, crosswalk_s=[],
                       spacing_m=1.5)
    assert curved.kind == "curve" and curved.parking_d_m is None and "lane_boundary" not in _kinds(curved)


def test_junctions_and_their_stop_lines():
    kw = {"length_m": 300.0, "junction_s_m": 150.0, "n_fwd": 1, "n_onc": 1, "lane_width_m": 3.5, "speed_limit_mps": 13.9,
              "cross_lanes_per_dir": 1, "spacing_m": 1.5}
    four = junction(np.random.default_rng(1), tee_side=0, **kw)
    tee = junction(np.random.default_rng(1), tee_side=1, **kw)
    assert four.kind == "four_way" and tee.kind == "t_junction" and four.junction_s_m == 150.0
    assert len(four.crosswalks) == len(four.stop_lines) == 4 and len(tee.crosswalks) == len(tee.stop_lines) == 3
    assert _kinds(four)["drivable_area"] == 2
    main, cross = four.roads
    # the cross road is perpendicular and its centre is the junction's
    assert cross.heading[0] - main.heading[0] == pytest.approx(np.pi / 2)
    jx, jy = main.to_world(np.array(150.0), np.array(0.0))
    cx, cy = cross.to_world(np.array(cross.length_m / 2), np.array(0.0))
    assert (float(cx), float(cy)) == (pytest.approx(float(jx)), pytest.approx(float(jy)))
    # the main road's stop lines sit before its crosswalks, one per direction
    s_lines = sorted((sl.direction, sl.s_m) for sl in four.stop_lines if sl.road == 0)
    assert s_lines == [(-1, 150.0 + 3.5 + 2.5 + 2.0), (1, 150.0 - 3.5 - 2.5 - 2.0)]
    # lane centres run through the junction box, the lane boundary between them breaks there
    assert sum(e.element_id.startswith("lane-0-0-") for e in four.map) == 1
    assert sum(e.element_id.startswith("bnd-0-0-") for e in four.map) == 2


def test_on_ramp_lane_exists_from_its_start_to_its_end():
    lay = on_ramp(np.random.default_rng(2), length_m=300.0, n_fwd=2, lane_width_m=3.5, speed_limit_mps=25.0,
                  ramp_start_s_m=40.0, join_s_m=120.0, end_s_m=200.0, spacing_m=1.5)
    road = lay.roads[0]
    assert lay.kind == "merge" and lay.merge_lane == 0 and (lay.merge_join_s_m, lay.merge_end_s_m) == (120.0, 200.0)
    d0 = road.lane_d[0]
    exists = ~np.isnan(d0)
    assert road.s[exists][0] == 40.0 and road.s[exists][-1] == 200.0
    i = road.index
    assert d0[i(40.0)] == pytest.approx(road.lane_d[1, 0] - 3.5 - 14.0)  # 14 m out where it starts
    assert d0[i(150.0)] == pytest.approx(road.lane_d[1, 0] - 3.5)  # alongside once joined
    assert road.left_ok[0, i(124.0)] == False and road.left_ok[0, i(126.0)] == True
    assert not road.right_ok[1].any()  # nobody moves onto the ramp
