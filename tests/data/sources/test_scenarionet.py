"""ScenarioNet scenario pickles → clips: the map features (lanes, road lines, nuScenes
boundary outlines, crosswalks), the swapped ego box, traffic lights from
``dynamic_map_states``, and bad input (one line naming file, clip, field; index files and
hostile pickles are never run)."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest
from source_records import (
    CAUTION,
    GO,
    STOP,
    need_sample,
    raises_one_line,
    scenarionet_with_lights,
)

from rad2cli.data.clip import SIGNAL_STATES
from rad2cli.data.sources import scenarionet
from rad2cli.errors import Rad2InputError
from rad2cli.safe_pickle import safe_load


def _write(tmp_path: Path, sc: dict) -> Path:
    p = tmp_path / "s.pkl"
    p.write_bytes(pickle.dumps(sc, protocol=4))
    return p


# --- the map -------------------------------------------------------------------------------

def test_read_map_kinds_and_ids():
    """Each feature type to its kind and id prefix; the closed nuScenes ``boundary_*``
    outline (within 0.5 m) is the drivable area and the lane polygon is dropped."""
    sq = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.2, 0.1]])  # ends 0.22 m from its start
    feats = {
        "1": {"type": "LANE_SURFACE_STREET", "polyline": [[0.0, 1.0, 0.0], [5.0, 1.0, 0.0]],
              "polygon": [[0.0, 0.0], [5.0, 0.0], [5.0, 2.0], [0.0, 2.0], [0.0, 0.0]]},
        "2": {"type": "ROAD_LINE_BROKEN_SINGLE_WHITE", "polyline": [[0.0, 2.0], [5.0, 2.0]]},
        "boundary_3": {"type": "ROAD_LINE_SOLID_SINGLE_WHITE", "polyline": sq},
        "4": {"type": "ROAD_EDGE_BOUNDARY", "polyline": [[0.0, -1.0], [5.0, -1.0]]},
        "5": {"type": "CROSSWALK", "polygon": [[1.0, 0.0], [2.0, 0.0], [2.0, 2.0], [1.0, 2.0]]},
        "6": {"type": "DRIVEWAY"}, "7": "not a feature",
    }
    got = {m.element_id: m for m in scenarionet.read_map(feats, Path("f.pkl"), "c")}
    assert {k: m.kind for k, m in got.items()} == {
        "lane_1": "lane_center", "line_2": "lane_boundary", "edge_boundary_3": "road_edge", "edge_4": "road_edge",
        "crosswalk_5": "crosswalk", "drivable_boundary_3": "drivable_area"}
    assert got["lane_1"].xs.tolist() == [0.0, 5.0] and got["lane_1"].ys.tolist() == [1.0, 1.0]
    assert got["drivable_boundary_3"].xs.size == 5  # a polygon: its last point is not its first, kept
    cw = got["crosswalk_5"]
    assert cw.xs.tolist() == [1.0, 2.0, 2.0, 1.0, 1.0] and cw.ys.tolist() == [0.0, 0.0, 2.0, 2.0, 0.0]
    del feats["boundary_3"]  # without outlines the lane polygons are the drivable area
    got = {m.element_id: m for m in scenarionet.read_map(feats, Path("f.pkl"), "c")}
    assert got["drivable_1"].kind == "drivable_area" and got["drivable_1"].xs.tolist() == [0.0, 5.0, 5.0, 0.0]


@pytest.mark.parametrize("poly, msg", [([[0.0, np.nan], [1.0, 1.0]], "non-finite"), ([1.0, 2.0], "shape"),
                                       ([["a", "b"]], "bad point list")])
def test_read_map_bad_points_name_the_feature(poly, msg):
    with pytest.raises(Rad2InputError, match=msg) as e:
        scenarionet.read_map({"9": {"type": "LANE_X", "polyline": poly}}, Path("f.pkl"), "c")
    assert (e.value.clip, e.value.field) == ("c", "map_features.9.polyline")
    with pytest.raises(Rad2InputError, match="map_features is not a dict"):
        scenarionet.read_map([1, 2], Path("f.pkl"), "c")


def test_a_vehicle_wider_than_long_is_swapped_back(tmp_path):
    sc = scenarionet_with_lights()
    sc.pop("dynamic_map_states")
    st = sc["tracks"]["ego"]["state"]
    st["length"], st["width"] = np.full(60, 1.73), np.full(60, 4.08)  # as the nuScenes converter stores the ego
    st["length"][3] = np.nan  # unobserved at step 3: its length (stored as width) is real, its width the default
    c = scenarionet.read_scenario(_write(tmp_path, sc))
    assert c.length[0, 10] == pytest.approx(4.08) and c.width[0, 10] == pytest.approx(1.73)
    assert c.length[0, 3] == pytest.approx(4.08) and c.width[0, 3] == pytest.approx(2.0)  # the vehicle default width


# --- traffic lights --------------------------------------------------------------------------

def test_scenarionet_traffic_lights_become_signals(tmp_path):
    clip = scenarionet.read_scenario(_write(tmp_path, scenarionet_with_lights()))
    got = {s.signal_id: s for s in clip.signals}
    assert sorted(got) == ["77", "91"]  # the light without a stop point is left out
    assert got["77"].lane_id == "lane_77" and (got["77"].stop_x, got["77"].stop_y) == (20.0, 0.0)
    assert got["77"].state.tolist() == [0] + [STOP] * 19 + [CAUTION] * 5 + [GO] * 35
    assert got["91"].lane_id == "" and got["91"].state.tolist() == [SIGNAL_STATES.index("arrow_stop")] * 60


def test_scenarionet_bad_light_is_one_line(tmp_path):
    sc = scenarionet_with_lights()
    sc["dynamic_map_states"]["77"]["state"]["object_state"][5] = "PURPLE"
    with pytest.raises(Rad2InputError) as e:
        scenarionet.read_scenario(_write(tmp_path, sc))
    assert "PURPLE" in e.value.message and e.value.field == "dynamic_map_states.77.state.object_state"
    sc["dynamic_map_states"]["77"]["state"]["object_state"] = ["TRAFFIC_LIGHT_RED"] * 7
    with pytest.raises(Rad2InputError, match="must list 60 states"):
        scenarionet.read_scenario(_write(tmp_path, sc))


# --- bad input on the real sample ---------------------------------------------------------------

@pytest.fixture
def sn_scene(tmp_path) -> tuple[Path, dict]:
    src = need_sample("scenarionet", "scenarionet") / "nuscenes_2" / "0.pkl"
    if not src.is_file():
        pytest.skip(f"{src} not found")
    return tmp_path / "scene.pkl", safe_load(src)


def test_scenarionet_index_files_are_skipped(sn_scene, tmp_path):
    path, scene = sn_scene
    path.write_bytes(pickle.dumps(scene, protocol=4))
    # An index file is never opened, even a hostile one.
    (tmp_path / "dataset_summary.pkl").write_bytes(b"garbage")
    (tmp_path / "dataset_mapping.pkl").write_bytes(b"garbage")
    assert [c.clip_id for c in scenarionet.read(tmp_path)] == ["scene-0757"]


def test_scenarionet_truncated_pickle(sn_scene):
    path, scene = sn_scene
    data = pickle.dumps(scene, protocol=4)
    path.write_bytes(data[: len(data) // 3])
    raises_one_line(scenarionet.read, path, path, "pickle")


def test_scenarionet_malicious_pickle_is_not_run(sn_scene, tmp_path):
    path, scene = sn_scene
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"echo pwned > {marker}",))

    scene["metadata"]["note"] = Evil()
    path.write_bytes(pickle.dumps(scene, protocol=4))
    raises_one_line(scenarionet.read, tmp_path, path, "forbidden class", "system")
    assert not marker.exists()


def test_scenarionet_nan_short_and_no_ego(sn_scene):
    path, scene = sn_scene
    ego = scene["metadata"]["sdc_id"]
    pos = scene["tracks"][ego]["state"]["position"]
    pos[12, 0] = np.inf
    path.write_bytes(pickle.dumps(scene, protocol=4))
    raises_one_line(scenarionet.read, path, path, "non-finite", "field state.position", "clip scene-0757")
    pos[12, 0] = 0.0
    saved = scene["metadata"].pop("sdc_id")
    path.write_bytes(pickle.dumps(scene, protocol=4))
    raises_one_line(scenarionet.read, path, path, "sdc_id")
    scene["metadata"]["sdc_id"] = saved
    for track in scene["tracks"].values():
        for key, arr in list(track["state"].items()):
            track["state"][key] = arr[:40]
    scene["metadata"].pop("ts", None)
    path.write_bytes(pickle.dumps(scene, protocol=4))
    raises_one_line(scenarionet.read, path, path, "shorter than 5 s")
