"""The helpers every real-log adapter shares (``sources/common``): kinds and default sizes,
file discovery, finiteness, angle wrapping, resampling tracks and polylines, rings, the
ego-path route and ``build_clip``'s checks (one line naming the source file, clip, field)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from source_records import need_sample

from rad2cli.data.clip import MapElement
from rad2cli.data.sources import common
from rad2cli.errors import Rad2InputError


def test_kind_and_size_defaults_and_overrides():
    assert common.kind_and_size(common.AV2_TYPES, "bus") == ("vehicle", (12.0, 2.6))
    assert common.kind_and_size(common.AV2_TYPES, "vehicle") == ("vehicle", (4.5, 2.0))
    assert common.kind_and_size(common.WOMD_TYPES, 2) == ("pedestrian", (0.7, 0.7))
    assert common.kind_and_size(common.SCENARIONET_TYPES, "TRAFFIC_CONE") == ("static", (0.4, 0.4))
    assert common.kind_and_size(common.SCENARIONET_TYPES, "SPACESHIP") == ("static", (1.0, 1.0))  # unknown


def test_find_files_sorted_recursive_and_excluded(tmp_path):
    (tmp_path / "b").mkdir()
    for p in ("b/2.pkl", "1.pkl", "dataset_summary.pkl", "notes.txt"):
        (tmp_path / p).write_text("")
    got = common.find_files(tmp_path, ["*.pkl"], "scenarionet", exclude=["dataset_summary.pkl"])
    assert got == [tmp_path / "1.pkl", tmp_path / "b" / "2.pkl"]
    assert common.find_files(tmp_path / "1.pkl", ["*.zzz"], "s") == [tmp_path / "1.pkl"]  # a file is taken as is
    with pytest.raises(Rad2InputError, match="s: dataset_summary.pkl is an index file"):
        common.find_files(tmp_path / "dataset_summary.pkl", ["*.pkl"], "s", exclude=["dataset_summary.pkl"])
    with pytest.raises(Rad2InputError, match=r"s: no \*\.a or \*\.b files found"):
        common.find_files(tmp_path, ["*.a", "*.b"], "s")
    with pytest.raises(Rad2InputError, match="s: path does not exist"):
        common.find_files(tmp_path / "nope", ["*"], "s")


def test_require_finite_names_the_first_bad_valid_step():
    v = np.array([[1.0, np.nan, 2.0], [np.inf, 0.0, 1.0]])
    common.require_finite(v, np.array([[True, False, True], [False, True, True]]), file="f", clip="c", field="x")
    with pytest.raises(Rad2InputError, match=r"index \(0, 1\)") as e:
        common.require_finite(v, np.ones((2, 3), bool), file="f", clip="c", field="x")
    assert (e.value.file, e.value.clip, e.value.field) == ("f", "c", "x")


def test_wrap_angle_and_first_line():
    np.testing.assert_allclose(common.wrap_angle([np.pi, -np.pi, 3 * np.pi / 2, 0.5]), [-np.pi, -np.pi, -np.pi / 2, 0.5])
    assert common.first_line(ValueError("one\ntwo")) == "one" and common.first_line(KeyError()) == "KeyError"


def test_arc_length_and_resample_polyline():
    xs, ys = np.array([0.0, 3.0, 3.0, 3.0]), np.array([0.0, 0.0, 0.0, 4.0])  # 3 m, a repeated point, 4 m
    assert common.arc_length(xs, ys).tolist() == [0.0, 3.0, 3.0, 7.0]
    rx, ry = common.resample_polyline(xs, ys, 8)  # every 1 m
    np.testing.assert_allclose(rx, [0, 1, 2, 3, 3, 3, 3, 3])
    np.testing.assert_allclose(ry, [0, 0, 0, 0, 1, 2, 3, 4])
    px, py = common.resample_polyline(np.array([2.0, 2.0]), np.array([1.0, 1.0]), 3)  # a point
    assert px.tolist() == [2.0] * 3 and py.tolist() == [1.0] * 3


def test_lane_centre_from_boundaries_is_their_mean():
    left = (np.array([0.0, 10.0]), np.array([2.0, 2.0]))
    right = (np.array([0.0, 5.0, 10.0]), np.array([-2.0, -2.0, -2.0]))
    cx, cy = common.lane_centre_from_boundaries(left, right, spacing=2.5)
    np.testing.assert_allclose(cx, [0.0, 2.5, 5.0, 7.5, 10.0])
    np.testing.assert_allclose(cy, 0.0, atol=1e-12)


def test_close_ring_both_ways():
    xs, ys = np.array([0.0, 1.0, 1.0]), np.array([0.0, 0.0, 1.0])
    assert common.close_ring(xs, ys, repeat_first=True)[0].tolist() == [0.0, 1.0, 1.0, 0.0]
    assert common.close_ring(xs, ys, repeat_first=False)[0].tolist() == [0.0, 1.0, 1.0]
    closed = np.append(xs, 0.0), np.append(ys, 0.0)
    assert common.close_ring(*closed, repeat_first=False)[0].tolist() == [0.0, 1.0, 1.0]
    assert common.close_ring(*closed, repeat_first=True)[0].tolist() == [0.0, 1.0, 1.0, 0.0]


def test_resample_2hz_to_10hz_interpolates_and_keeps_validity():
    times = np.array([0.0, 0.5, 1.0, 1.5])
    x = np.array([[0.0, 1.0, 2.0, 3.0]])
    yaw = np.array([[np.pi - 0.1, -np.pi + 0.1, 0.0, 0.0]])  # crosses ±pi between samples 0 and 1
    valid = np.array([[True, True, True, False]])
    out, v = common.resample_tracks(times, {"x": x, "yaw": yaw}, valid, 0.1)
    assert v.shape == (1, 16)
    assert v[0, :11].all() and not v[0, 11:].any()  # (1.0, 1.5) has an invalid neighbour
    assert out["x"][0, 3] == pytest.approx(0.6)
    # Passes through pi (the short way), not through 0.
    assert out["yaw"][0, 2] == pytest.approx(np.pi - 0.02) and out["yaw"][0, 3] == pytest.approx(-np.pi + 0.02)
    assert np.all(out["x"][0, 11:] == 0.0)
    same, _ = common.resample_tracks(np.arange(4) * 0.1, {"x": x}, valid, 0.1)
    assert same["x"] is x
    with pytest.raises(ValueError, match="strictly increasing"):
        common.resample_tracks(np.array([0.0, 0.0]), {"x": x[:, :2]}, valid[:, :2])


def test_route_follows_the_ego_then_extends_30_m():
    t = np.arange(11) * 0.1
    r = common.route_from_ego(10.0 * t, np.zeros(11), np.zeros(11), np.ones(11, bool))  # 10 m along +x
    np.testing.assert_allclose(r.xs, np.arange(41.0))
    np.testing.assert_allclose(r.ys, 0.0)


def test_route_for_a_stopped_ego_is_the_extension():
    t = 60
    r = common.route_from_ego(np.full(t, 5.0), np.zeros(t), np.full(t, np.pi / 2), np.ones(t, bool))
    assert r.kind == "route" and r.xs[0] == 5.0 and r.ys[0] == 0.0
    assert r.ys[-1] == pytest.approx(30.0) and np.allclose(r.xs, 5.0)


def test_av2_boundary_average_matches_stored_centreline():
    # The map stores centrelines; the fallback (mean of resampled boundaries) should agree.
    folder = need_sample("av2/forecasting", "av2")
    data = json.loads(next(folder.rglob("log_map_archive_*.json")).read_text())
    errs = []
    for lane in data["lane_segments"].values():
        xy = lambda pts: (np.array([p["x"] for p in pts]), np.array([p["y"] for p in pts]))
        cx, cy = common.lane_centre_from_boundaries(xy(lane["left_lane_boundary"]), xy(lane["right_lane_boundary"]))
        sx, sy = xy(lane["centerline"])
        q, p = np.stack([cx, cy], 1), np.stack([sx, sy], 1)
        errs.append(np.median(np.sqrt(((q[:, None] - p[None]) ** 2).sum(-1).min(1))))
    assert np.median(errs) < 0.5


# --- build_clip ----------------------------------------------------------------------------------

T = 60


def _kw(**change) -> dict:
    t = np.arange(T) * 0.1
    fields = {"x": np.stack([5.0 * t, 5.0 * t + 20]), "y": np.zeros((2, T)), "yaw": np.zeros((2, T)),
              "vx": np.full((2, T), 5.0), "vy": np.zeros((2, T)), "length": np.full((2, T), 4.5),
              "width": np.full((2, T), 2.0)}
    kw = {"file": "scenario_x.parquet", "clip_id": "s1", "source": "av2", "ego_track_id": "AV", "track_ids": ["AV", "b"],
              "kinds": ["vehicle", "vehicle"], "times": t, "valid": np.ones((2, T), bool), "fields": fields, "map_elements": []}
    return {**kw, **change}


def test_ingest_refusal_names_the_source_file():
    """Sources build clips through build_clip, which applies the bounds with the source file."""
    kw = _kw()
    far = MapElement("lane9", "lane_center", np.array([0.0, 3e7]), np.zeros(2))
    assert common.build_clip(**kw).num_tracks == 2
    with pytest.raises(Rad2InputError) as e:
        common.build_clip(**{**kw, "map_elements": [far]})
    assert (e.value.file, e.value.clip, e.value.field) == ("scenario_x.parquet", "s1", "xs")
    kw["fields"]["length"][1, 7] = 45.0  # a 45 m box
    with pytest.raises(Rad2InputError, match=r"box sizes must be in \(0, 30\] m") as e:
        common.build_clip(**kw)
    assert (e.value.file, e.value.field) == ("scenario_x.parquet", "length")


def test_build_clip_zeroes_invalid_steps_wraps_yaw_and_adds_the_route():
    kw = _kw()
    kw["valid"][1, 10:20] = False
    kw["fields"]["x"][1, 10:20] = np.nan  # garbage on invalid steps is never read
    kw["fields"]["yaw"][0] = 2 * np.pi + 0.25
    c = common.build_clip(**kw)
    assert c.x[1, 10:20].tolist() == [0.0] * 10 and not c.valid[1, 10:20].any()
    np.testing.assert_allclose(c.yaw[0], 0.25)
    assert [m.kind for m in c.map] == ["route"] and c.scenario == "unknown" and c.dt == 0.1


@pytest.mark.parametrize("change, match, field", [
    ({"track_ids": ["AV", "AV"]}, "found more than once", "track_id"),
    ({"ego_track_id": "EGO"}, "'EGO' not found", "track_id"),
    ({"times": np.arange(T) * 0.05}, r"lasts 3\.0 s, shorter than 5 s", "timestep"),
    ({"times": np.r_[np.arange(T - 1) * 0.1, 0.0]}, "not strictly increasing", "timestep"),
    ({"valid": np.r_[[np.zeros(T, bool)], [np.ones(T, bool)]]}, "ego track has no valid steps", "valid"),
])
def test_build_clip_refusals_name_the_source_field(change, match, field):
    with pytest.raises(Rad2InputError, match=match) as e:
        common.build_clip(**_kw(field_names={"time": "timestep"}, **change))
    assert (e.value.file, e.value.clip, e.value.field) == ("scenario_x.parquet", "s1", field)


def test_build_clip_holds_signal_states_onto_the_grid():
    t = np.arange(0, 6.01, 0.5)  # a 2 Hz source
    kw = _kw(times=t, valid=np.ones((2, t.size), bool))
    kw["fields"] = {k: v[:, :t.size] for k, v in kw["fields"].items()}
    c = common.build_clip(**kw, signals=[("7", "lane_7", 30.0, 0.0, np.array([1] * 6 + [3] * 7))])
    (s,) = c.signals
    assert c.num_steps == 61 and s.state.tolist() == [1] * 30 + [3] * 31 and s.lane_id == "lane_7"
