"""The Argoverse 2 map archive → map elements (``sources/av2_map``), on hand-written JSON:
lane centres (stored, or the mean of the boundaries), shared boundaries kept once,
drivable areas as polygons and outlines, crosswalk outlines, list-form sections, and bad
input (one line naming the file, clip and JSON field)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rad2cli.data.sources.av2_map import read_map
from rad2cli.errors import Rad2InputError


def _pts(*xy):
    return [{"x": x, "y": y, "z": 0.0} for x, y in xy]


def _archive() -> dict:
    return {
        "lane_segments": {
            "1": {"centerline": _pts((0, 0), (10, 0)), "left_lane_boundary": _pts((0, 2), (10, 2)),
                  "right_lane_boundary": _pts((0, -2), (10, -2))},
            # its right boundary is lane 1's left one; no centreline stored
            "2": {"left_lane_boundary": _pts((0, 6), (10, 6)), "right_lane_boundary": _pts((0, 2), (10, 2))},
            # oncoming: its left boundary is lane 1's right one, stored the other way round
            "3": {"centerline": _pts((10, -4), (0, -4)), "left_lane_boundary": _pts((10, -2), (0, -2)),
                  "right_lane_boundary": _pts((10, -6), (0, -6))},
        },
        "drivable_areas": {"5": {"area_boundary": _pts((0, -2), (10, -2), (10, 6), (0, 6))}},
        "pedestrian_crossings": {"9": {"edge1": _pts((4, -2), (4, 6)), "edge2": _pts((6, -2), (6, 6))}},
    }


def _read(tmp_path, data) -> dict:
    p = tmp_path / "log_map_archive_x.json"
    p.write_text(json.dumps(data))
    return {m.element_id: m for m in read_map(p, "x")}


def test_elements_of_a_hand_written_archive(tmp_path):
    got = _read(tmp_path, _archive())
    assert {k: m.kind for k, m in got.items()} == {
        "lane_1": "lane_center", "lane_1_left": "lane_boundary", "lane_1_right": "lane_boundary",
        "lane_2": "lane_center", "lane_2_left": "lane_boundary",  # lane 2's right is lane 1's left: kept once
        "lane_3": "lane_center", "lane_3_right": "lane_boundary",  # lane 3's left is lane 1's right, reversed
        "drivable_5": "drivable_area", "edge_5": "road_edge", "crosswalk_9": "crosswalk"}
    assert got["lane_1"].xs.tolist() == [0.0, 10.0]  # the stored centreline
    np.testing.assert_allclose(got["lane_2"].xs, np.arange(11.0))  # none stored: the boundaries' mean, every 1 m
    np.testing.assert_allclose(got["lane_2"].ys, 4.0)
    assert got["drivable_5"].xs.tolist() == [0.0, 10.0, 10.0, 0.0]  # a polygon: first point not repeated
    assert got["edge_5"].xs.tolist() == [0.0, 10.0, 10.0, 0.0, 0.0]  # its outline: closed
    cw = got["crosswalk_9"]
    assert cw.xs.tolist() == [4.0, 4.0, 6.0, 6.0, 4.0] and cw.ys.tolist() == [-2.0, 6.0, 6.0, -2.0, -2.0]


def test_lane_without_centreline_is_the_mean_of_its_boundaries(tmp_path):
    data = {"lane_segments": {"3": {"left_lane_boundary": _pts((0, 4), (8, 4)),
                                    "right_lane_boundary": _pts((0, 0), (4, 0), (8, 0))}}}
    lane = _read(tmp_path, data)["lane_3"]
    np.testing.assert_allclose(lane.xs, np.arange(9.0))
    np.testing.assert_allclose(lane.ys, 2.0)


def test_sections_as_lists_with_ids(tmp_path):
    data = {"lane_segments": [{"id": 7, **_archive()["lane_segments"]["1"]}], "drivable_areas": [],
            "pedestrian_crossings": []}
    assert sorted(_read(tmp_path, data)) == ["lane_7", "lane_7_left", "lane_7_right"]


@pytest.mark.parametrize("edit, field, msg", [
    (lambda d: d["lane_segments"]["1"].update(centerline=[{"x": 0.0}]), "lane_segments.1.centerline",
     "bad point list"),
    (lambda d: d["lane_segments"]["2"].update(left_lane_boundary=[]), "lane_segments.2.left_lane_boundary",
     "empty point list"),
    (lambda d: d["drivable_areas"]["5"]["area_boundary"][1].update(x=float("inf")), "drivable_areas.5.area_boundary",
     "non-finite"),
    (lambda d: d["pedestrian_crossings"]["9"].pop("edge2"), "pedestrian_crossings.9.edge2", "bad point list"),
    (lambda d: d.update(drivable_areas="oops"), "drivable_areas", "section drivable_areas is malformed"),
])
def test_bad_archive_is_one_line_naming_the_field(tmp_path, edit, field, msg):
    data = _archive()
    edit(data)
    with pytest.raises(Rad2InputError, match=msg) as e:
        _read(tmp_path, data)
    assert (e.value.clip, e.value.field) == ("x", field) and str(e.value.file).endswith("log_map_archive_x.json")


def test_unreadable_or_non_object_json(tmp_path):
    p = tmp_path / "m.json"
    p.write_text("[1, 2]")
    with pytest.raises(Rad2InputError, match="map JSON is not an object"):
        read_map(p, "x")
    p.write_text('{"lane_segments": ')
    with pytest.raises(Rad2InputError, match="unreadable map JSON") as e:
        read_map(p, "x")
    assert "\n" not in str(e.value)
    with pytest.raises(Rad2InputError, match="unreadable map JSON"):
        read_map(tmp_path / "missing.json", "x")
