"""Turning a scene into a logged clip (``synthetic/realise``): the clip contract, sizes per
kind, the expert never touching anyone, the route along the ego's path, velocities that
match the positions, and a hand-built scene realised."""

from __future__ import annotations

import re

import numpy as np
import pytest
from synthetic_geometry import (
    SEED,
    accel,
    clip_boxes,
    ego_hits,
    point_polyline_distance,
    speed,
)

from rad2cli.data.clip import MAP_KINDS, TRACK_KINDS



def test_clip_contract(clips):
    for c in clips:
        assert re.fullmatch(rf"syn-{SEED}-\d{{5}}", c.clip_id)
        assert c.source == "synthetic" and c.ego_track_id == "ego" and c.dt == pytest.approx(0.1)
        assert 10.0 - 1e-9 <= c.duration_s <= 20.0 + 1e-9
        assert 2 <= c.num_tracks <= 40
        assert len(set(c.track_ids.tolist())) == c.num_tracks
        assert set(c.kinds.tolist()) <= set(TRACK_KINDS)
        shape = (c.num_tracks, c.num_steps)
        for name in ("x", "y", "yaw", "vx", "vy", "length", "width", "valid"):
            assert getattr(c, name).shape == shape, name
        assert c.valid[c.ego_index].all()
        for name in ("x", "y", "yaw", "vx", "vy", "length", "width"):
            assert not getattr(c, name)[~c.valid].any(), f"{c.clip_id}: {name} nonzero where invalid"
        assert all(m.kind in MAP_KINDS for m in c.map)
        assert len(c.map_of_kind("route")) == 1
        assert all(len(c.map_of_kind(k)) >= 1 for k in ("lane_center", "lane_boundary", "road_edge",
                                                        "drivable_area"))


def test_sizes_per_kind(clips):
    for c in clips:
        for i, k in enumerate(c.kinds):
            L, W = c.length[i][c.valid[i]], c.width[i][c.valid[i]]
            if k == "pedestrian":
                assert np.allclose(L, 0.6) and np.allclose(W, 0.6)
            elif k in ("vehicle", "static"):
                assert ((L >= 4.0) & (L <= 12.5) & (W >= 1.7) & (W <= 2.6)).all()


def test_ego_never_overlaps_any_agent(clips):
    for c in clips:
        hits = ego_hits(c, clip_boxes(c, c.ego_index))
        assert not hits.any(), f"{c.clip_id} ({c.scenario}): ego overlaps {c.track_ids[[i for i in range(c.num_tracks) if i != c.ego_index]][hits]}"


def test_route_is_the_ego_path_and_extends_past_its_end(clips):
    for c in clips:
        e = c.ego_index
        r = c.route
        dist, along = point_polyline_distance(c.x[e], c.y[e], r.xs, r.ys)
        assert dist.max() < 0.5, c.clip_id
        total = np.hypot(np.diff(r.xs), np.diff(r.ys)).sum()
        assert total - along[-1] >= 30.0, c.clip_id


def test_velocity_matches_finite_differences_and_yaw_follows_path(clips):
    for c in clips:
        v3 = c.valid[:, :-2] & c.valid[:, 1:-1] & c.valid[:, 2:]
        fdx = (c.x[:, 2:] - c.x[:, :-2]) / (2 * c.dt)
        fdy = (c.y[:, 2:] - c.y[:, :-2]) / (2 * c.dt)
        err = np.hypot(fdx - c.vx[:, 1:-1], fdy - c.vy[:, 1:-1])[v3]
        assert err.max(initial=0.0) < 1e-6, c.clip_id
        e = c.ego_index
        sp = speed(c, e)
        moving = sp > 1.0
        dyaw = np.angle(np.exp(1j * (np.arctan2(c.vy[e], c.vx[e]) - c.yaw[e])))
        assert np.abs(dyaw[moving]).max(initial=0.0) < 0.05, c.clip_id
        assert sp.max() <= 30.0 and np.abs(accel(c, e)).max() < 8.0, c.clip_id
        step_yaw = np.abs(np.angle(np.exp(1j * np.diff(c.yaw[e]))))
        assert step_yaw.max() < 0.2, c.clip_id


def _hand_scene(max_attempts=4):
    from rad2cli.data.sources.synthetic.config import SyntheticConfig
    from rad2cli.data.sources.synthetic.layouts import open_road
    from rad2cli.data.sources.synthetic.scene import Scene

    lay = open_road(np.random.default_rng(0), length_m=400.0, n_fwd=1, n_onc=0, lane_width_m=3.5,
                    speed_limit_mps=12.0, curves=[], parking=False, crosswalk_s=[], spacing_m=1.5)
    sc = Scene("hand", lay, 101, 0.1, np.random.default_rng(1), SyntheticConfig(max_attempts=max_attempts))
    sc.add_vehicle(sc.ego_driver(12.0, lane_changes=False), 0, 0, s=30.0, v=10.0)
    sc.add_vehicle(sc.driver(12.0), 0, 0, s=60.0, v=10.0)
    sc.add_walker(0, 20.0, sc.layout.sidewalk_d_m[0], 1.2)
    return sc


def test_a_hand_built_scene_is_logged_with_ids_kinds_and_route():
    from rad2cli.data.sources.synthetic.realise import realise

    c = realise(_hand_scene(), "hand-0")
    assert (c.clip_id, c.source, c.scenario, c.ego_track_id) == ("hand-0", "synthetic", "hand", "ego")
    assert c.track_ids.tolist() == ["ego", "veh-001", "ped-001"] and c.kinds.tolist() == ["vehicle", "vehicle",
                                                                                          "pedestrian"]
    assert c.num_steps == 101 and c.valid.all()
    assert np.allclose(c.length[2], 0.6) and np.allclose(np.hypot(c.vx[2], c.vy[2]), 1.2)
    r = c.route
    dist, along = point_polyline_distance(c.x[0], c.y[0], r.xs, r.ys)
    assert dist.max() < 0.05 and along[0] == pytest.approx(20.0, abs=0.1)  # starts 20 m behind the ego
    total = np.hypot(np.diff(r.xs), np.diff(r.ys)).sum()
    assert total - along[-1] == pytest.approx(60.0, abs=0.1)  # and reaches 60 m past its end


def test_an_agent_that_would_touch_the_ego_is_dropped():
    """A car parked in the ego's lane 3 m ahead of it cannot be avoided: the expert gets more
    cautious, then the background car is removed and the clip is logged without it."""
    from rad2cli.data.sources.synthetic.realise import realise

    sc = _hand_scene(max_attempts=1)
    sc.add_static(0, 37.0, sc.lane_d(0, 0, 37.0))
    c = realise(sc, "hand-1")
    assert sc.dropped >= 1 and "static-001" not in c.track_ids.tolist()
    assert not ego_hits(c, clip_boxes(c, c.ego_index)).any()
