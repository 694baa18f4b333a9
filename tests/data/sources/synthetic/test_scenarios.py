"""The scenario families (``synthetic/scenarios``) and the source's entry points: clip i of
seed s is the same clip in any order, families cycle over indices, layouts vary, and each
family's defining event happens (a hard-braking lead, a cut-in, a crossing pedestrian, a
merge, a slow lead overtaken, stop-and-go, a start from standstill, a tight curve) and holding
the initial speed collides in the safety families. Geometry is checked independently of the
generator (``tests/data/synthetic_geometry.py``)."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic_geometry import (
    PER_FAMILY,
    accel,
    by_family,
    constant_velocity_ego,
    ego_hits,
    lane_frame,
    point_polyline_distance,
    speed,
    start_lane,
)

from rad2cli.data.sources.synthetic import (
    SCENARIOS,
    generate,
    generate_clip,
    scenario_of,
)
from rad2cli.data.sources.synthetic.scenarios import BUILDERS
from rad2cli.errors import Rad2InputError



def test_same_seed_same_clip_and_different_seed_differs():
    a, b, c = generate_clip(5, 3), generate_clip(5, 3), generate_clip(5, 4)
    for name in ("x", "y", "yaw", "vx", "vy", "length", "width", "valid"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert [m.element_id for m in a.map] == [m.element_id for m in b.map]
    for ma, mb in zip(a.map, b.map):
        np.testing.assert_array_equal(ma.xs, mb.xs)
    assert a.x.shape != c.x.shape or not np.array_equal(a.x, c.x)
    # generate() yields exactly generate_clip(i, seed): clips are independent of order.
    second = list(generate(3, 3))[2]
    np.testing.assert_array_equal(second.x, generate_clip(2, 3).x)


def test_families_cycle_evenly_over_indices():
    names = [scenario_of(i) for i in range(80)]
    assert set(names) == set(SCENARIOS) and len(SCENARIOS) == 8
    assert all(names.count(s) == 10 for s in SCENARIOS)


def test_every_family_has_a_builder_and_bad_indices_are_refused():
    assert tuple(BUILDERS) == SCENARIOS
    with pytest.raises(Rad2InputError, match="must be non-negative"):
        generate_clip(-1, 0)
    with pytest.raises(Rad2InputError, match="must be >= 0"):
        list(generate(-2, 0))
    assert [c.clip_id for c in generate(0, 5)] == []


def test_layout_variety(clips):
    n_crosswalk_clips = sum(1 for c in clips if c.map_of_kind("crosswalk"))
    n_junctions = sum(1 for c in clips if len(c.map_of_kind("drivable_area")) > 1 and c.scenario != "merge")
    assert n_crosswalk_clips >= PER_FAMILY and n_junctions >= 2
    kinds = {k for c in clips for k in c.kinds}
    assert {"vehicle", "pedestrian", "static"} <= kinds


def test_lead_brake_lead_decelerates_hard(clips):
    for c in by_family(clips, "lead_brake"):
        e = c.ego_index
        lane = start_lane(c)
        _, ego_along = lane_frame(c, lane, e, 0)
        found = False
        for i in np.flatnonzero((c.kinds == "vehicle") & c.valid[:, 0]):
            dist, along = lane_frame(c, lane, i, 0)
            if i != e and dist[0] < 1.0 and 0 < along[0] - ego_along[0] < 80:
                found |= bool(np.nanmin(accel(c, i)) < -4.0)
        assert found, c.clip_id


def test_cut_in_vehicle_enters_ego_lane_ahead(clips):
    for c in by_family(clips, "cut_in"):
        e = c.ego_index
        lane = start_lane(c)
        _, ego_along = lane_frame(c, lane, e)
        found = False
        for i in np.flatnonzero(c.valid[:, 0]):
            dist, along = lane_frame(c, lane, i)
            if i == e or not 2.0 < dist[0] < 5.0:
                continue
            ahead = (along - ego_along > 0) & (along - ego_along < 40)
            found |= bool((c.valid[i] & (dist < 0.8) & ahead).any())
        assert found, c.clip_id


def test_pedestrian_crosses_the_ego_route_ahead(clips):
    for c in by_family(clips, "ped_crossing"):
        e = c.ego_index
        r = c.route
        found = False
        for i in np.flatnonzero(c.kinds == "pedestrian"):
            m = c.valid[i]
            dist, along = point_polyline_distance(c.x[i][m], c.y[i][m], r.xs, r.ys)
            _, ego_along = point_polyline_distance(c.x[e][m], c.y[e][m], r.xs, r.ys)
            found |= bool(((dist < 1.0) & (along > ego_along)).any())
        assert found and c.map_of_kind("crosswalk"), c.clip_id


def test_merge_vehicle_joins_ego_lane_ahead(clips):
    for c in by_family(clips, "merge"):
        e = c.ego_index
        r = c.route
        found = False
        for i in range(c.num_tracks):
            if i == e or not c.valid[i, 0]:
                continue
            d0, _ = point_polyline_distance(c.x[i, :1], c.y[i, :1], r.xs, r.ys)
            if d0[0] < 4.5:  # starts off the ego's lane and its neighbour-lane centre
                continue
            m = c.valid[i]
            dist, along = point_polyline_distance(c.x[i][m], c.y[i][m], r.xs, r.ys)
            _, ego_along = point_polyline_distance(c.x[e][m], c.y[e][m], r.xs, r.ys)
            found |= bool(((dist < 0.5) & (along > ego_along)).any())
        assert found, c.clip_id


def test_naive_constant_velocity_collides_in_safety_families(clips):
    """The risk is real: holding the initial speed along the route hits someone."""
    for fam in ("lead_brake", "cut_in", "ped_crossing", "merge"):
        fam_clips = by_family(clips, fam)
        collide = [bool(ego_hits(c, constant_velocity_ego(c)).any()) for c in fam_clips]
        assert sum(collide) >= len(fam_clips) - 1, (fam, collide)


def test_slow_lead_ego_overtakes_by_changing_lane(clips):
    for c in by_family(clips, "slow_lead"):
        e = c.ego_index
        lane = start_lane(c)
        away, _ = lane_frame(c, lane, e)
        assert away.max() > 2.5, c.clip_id  # it overtook (and may have returned after)
        _, ego_along = lane_frame(c, lane, e, 0)
        lead_speeds = []
        for i in np.flatnonzero(c.valid[:, 0]):
            dist, along = lane_frame(c, lane, i, 0)
            if i != e and dist[0] < 1.0 and 0 < along[0] - ego_along[0] < 60:
                lead_speeds.append(speed(c, i)[0])
        assert lead_speeds and min(lead_speeds) < 0.75 * speed(c, e).max(), c.clip_id


def test_stop_and_go_ego_stops_and_restarts(clips):
    for c in by_family(clips, "stop_and_go"):
        sp = speed(c, c.ego_index)
        t_stop = np.flatnonzero(sp < 1.0)
        assert sp[0] > 3.0 and t_stop.size and (sp[t_stop[0]:] > 3.0).any(), c.clip_id


def test_start_from_stop_ego_starts_at_standstill(clips):
    for c in by_family(clips, "start_from_stop"):
        sp = speed(c, c.ego_index)
        assert sp[0] < 0.1 and sp.max() > 3.0, c.clip_id


def test_curve_ego_slows_for_a_tight_curve(clips):
    for c in by_family(clips, "curve"):
        r = c.route
        hd = np.unwrap(np.arctan2(np.diff(r.ys), np.diff(r.xs)))
        seg = np.hypot(np.diff(r.xs), np.diff(r.ys))
        kappa = np.abs(np.diff(hd)) / (0.5 * (seg[1:] + seg[:-1]))
        assert kappa.max() > 1 / 260.0, c.clip_id
        sp = speed(c, c.ego_index)
        assert sp.min() < 0.95 * sp[0], c.clip_id
