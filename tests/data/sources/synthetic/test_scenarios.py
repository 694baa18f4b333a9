"""The embedded synthetic source: determinism, contract, geometry, kinematics, the expert's
collision-freedom and each scenario family's defining event.

Geometry checks are written here independently of the generator (own SAT, own
point-to-polyline distance, OpenCV point-in-polygon).
"""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from rad2cli.data.clip import MAP_KINDS, TRACK_KINDS
from rad2cli.data.sources.synthetic import (SCENARIOS, SyntheticConfig, generate, generate_clip, scenario_of)
from rad2cli.errors import Rad2InputError

SEED = 11
PER_FAMILY = 4


@pytest.fixture(scope="module")
def clips():
    return [generate_clip(i, SEED) for i in range(PER_FAMILY * len(SCENARIOS))]


def by_family(clips, family):
    out = [c for c in clips if c.scenario == family]
    assert len(out) == PER_FAMILY
    return out


# --- independent geometry ------------------------------------------------------------

def sat_overlap(a, b):
    """a, b: (..., 5) arrays of (x, y, yaw, length, width). True where the boxes overlap."""
    def axes(p):
        c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
        return [(c, s), (-s, c)]

    def radius(p, ux, uy):
        c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
        return p[..., 3] / 2 * np.abs(c * ux + s * uy) + p[..., 4] / 2 * np.abs(-s * ux + c * uy)

    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    separated = np.zeros(dx.shape, bool)
    for ux, uy in axes(a) + axes(b):
        separated |= np.abs(dx * ux + dy * uy) > radius(a, ux, uy) + radius(b, ux, uy)
    return ~separated


def boxes(clip, rows=slice(None)):
    return np.stack([clip.x[rows], clip.y[rows], clip.yaw[rows], clip.length[rows], clip.width[rows]], axis=-1)


def ego_hits(clip, ego_box):
    """Per agent: does ``ego_box`` (T, 5) overlap it at any step where the agent is valid?"""
    e = clip.ego_index
    agents = [i for i in range(clip.num_tracks) if i != e]
    ov = sat_overlap(ego_box[None], boxes(clip, agents)) & clip.valid[agents]
    return ov.any(axis=1)


def point_polyline_distance(px, py, xs, ys):
    """Distance (P,) of points to a polyline, and the arc length (P,) of the nearest point."""
    ax, ay, bx, by = xs[:-1], ys[:-1], xs[1:], ys[1:]
    seg = np.hypot(bx - ax, by - ay)
    u = ((px[:, None] - ax) * (bx - ax) + (py[:, None] - ay) * (by - ay)) / np.maximum(seg**2, 1e-12)
    u = np.clip(u, 0, 1)
    qx, qy = ax + u * (bx - ax), ay + u * (by - ay)
    dist = np.hypot(px[:, None] - qx, py[:, None] - qy)
    j = dist.argmin(axis=1)
    along = np.concatenate([[0.0], np.cumsum(seg)])[j] + u[np.arange(px.size), j] * seg[j]
    return dist[np.arange(px.size), j], along


def speed(clip, i):
    return np.hypot(clip.vx[i], clip.vy[i])


def accel(clip, i):
    """Longitudinal acceleration (T,) from finite differences of speed; NaN next to invalid steps."""
    a = np.gradient(speed(clip, i), clip.dt)
    v = clip.valid[i]
    ok = v & np.concatenate([[True], v[:-1]]) & np.concatenate([v[1:], [True]])
    return np.where(ok, a, np.nan)


def start_lane(clip):
    """The lane-centre polyline the ego starts on."""
    e = clip.ego_index
    lanes = clip.map_of_kind("lane_center")
    d = [point_polyline_distance(clip.x[e, :1], clip.y[e, :1], m.xs, m.ys)[0][0] for m in lanes]
    return lanes[int(np.argmin(d))]


def lane_frame(clip, lane, i, t=slice(None)):
    """(lateral distance, arc length) of track i along a lane polyline at steps t."""
    return point_polyline_distance(np.atleast_1d(clip.x[i, t]), np.atleast_1d(clip.y[i, t]), lane.xs, lane.ys)


def constant_velocity_ego(clip):
    """Ego boxes (T, 5) of a naive planner holding the initial speed along the route."""
    e = clip.ego_index
    r = clip.route
    _, s0 = point_polyline_distance(clip.x[e, :1], clip.y[e, :1], r.xs, r.ys)
    seg = np.hypot(np.diff(r.xs), np.diff(r.ys))
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = s0[0] + speed(clip, e)[0] * clip.dt * np.arange(clip.num_steps)
    x, y = np.interp(s, cum, r.xs), np.interp(s, cum, r.ys)
    j = np.clip(np.searchsorted(cum, s) - 1, 0, seg.size - 1)
    yaw = np.arctan2(np.diff(r.ys), np.diff(r.xs))[j]
    return np.stack([x, y, yaw, clip.length[e], clip.width[e]], axis=-1)


# --- determinism and contract ----------------------------------------------------------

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


def test_config_is_validated():
    with pytest.raises(Rad2InputError, match="scenario"):
        SyntheticConfig(scenarios=("drifting",))
    with pytest.raises(Rad2InputError):
        SyntheticConfig(duration_range_s=(20.0, 10.0))
    only = SyntheticConfig(scenarios=("curve",))
    assert generate_clip(1, 0, only).scenario == "curve"


# --- safety of the expert ----------------------------------------------------------------

def test_ego_never_overlaps_any_agent(clips):
    for c in clips:
        hits = ego_hits(c, boxes(c, c.ego_index))
        assert not hits.any(), f"{c.clip_id} ({c.scenario}): ego overlaps {c.track_ids[[i for i in range(c.num_tracks) if i != c.ego_index]][hits]}"


def test_sat_helper_known_answers():
    a = np.array([0.0, 0.0, 0.0, 4.0, 2.0])
    assert sat_overlap(a, np.array([3.9, 0.0, 0.0, 4.0, 2.0]))
    assert not sat_overlap(a, np.array([4.1, 0.0, 0.0, 4.0, 2.0]))
    # rotated 45 deg: corner reach is 3*sqrt(2)/2 ~ 2.12 along x from its centre
    assert not sat_overlap(a, np.array([4.2, 0.0, np.pi / 4, 3.0, 3.0]))
    assert sat_overlap(a, np.array([4.0, 0.0, np.pi / 4, 3.0, 3.0]))


# --- geometry ------------------------------------------------------------------------------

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


def test_route_is_the_ego_path_and_extends_past_its_end(clips):
    for c in clips:
        e = c.ego_index
        r = c.route
        dist, along = point_polyline_distance(c.x[e], c.y[e], r.xs, r.ys)
        assert dist.max() < 0.5, c.clip_id
        total = np.hypot(np.diff(r.xs), np.diff(r.ys)).sum()
        assert total - along[-1] >= 30.0, c.clip_id


def test_layout_variety(clips):
    n_crosswalk_clips = sum(1 for c in clips if c.map_of_kind("crosswalk"))
    n_junctions = sum(1 for c in clips if len(c.map_of_kind("drivable_area")) > 1 and c.scenario != "merge")
    assert n_crosswalk_clips >= PER_FAMILY and n_junctions >= 2
    kinds = {k for c in clips for k in c.kinds}
    assert {"vehicle", "pedestrian", "static"} <= kinds


# --- kinematics ------------------------------------------------------------------------------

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


# --- scenario families ---------------------------------------------------------------------------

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
