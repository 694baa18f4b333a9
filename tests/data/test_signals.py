"""Traffic-signal states: WOMD ``dynamic_map_states`` and ScenarioNet ``dynamic_map_states``
records built in their real formats → the ``signals`` table → clips again; bad values;
datasets without signals keep their version; the real samples carry none."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.data.clip import SIGNAL_STATES
from rad2cli.data.signals import hold_states
from rad2cli.data.sources import scenarionet, womd, womd_proto
from rad2cli.data.store import open_dataset, write_dataset
from rad2cli.data.verify import verify_version
from rad2cli.errors import Rad2InputError
from test_sources_real import _tfrecord

runner = CliRunner()
STOP, CAUTION, GO = (SIGNAL_STATES.index(s) for s in ("stop", "caution", "go"))
ARROW_GO = SIGNAL_STATES.index("arrow_go")


def womd_with_signals(num_steps: int = 91, scenario_id: str = "lights") -> bytes:
    """A Scenario (ego along +x at 5 m/s, lane 7 along +x, lane 8 beside it) whose dynamic
    map states give lane 7 red for steps 0-39, yellow 40-49, green 50+ (stop point x = 30 m),
    and lane 8 a green arrow from step 20 only (stop point (30, 3.5)); lane 9 is not in the map."""
    sc = womd_proto.Scenario(scenario_id=scenario_id, sdc_track_index=0, current_time_index=10)
    sc.timestamps_seconds.extend(0.1 * i for i in range(num_steps))
    tr = sc.tracks.add(id=5, object_type=womd_proto.Track.TYPE_VEHICLE)
    for i in range(num_steps):
        tr.states.add(center_x=0.5 * i, center_y=0.0, length=4.5, width=2.0, velocity_x=5.0, valid=True)
    for fid, y in ((7, 0.0), (8, 3.5)):
        lane = sc.map_features.add(id=fid).lane
        lane.polyline.extend(womd_proto.MapPoint(x=float(x), y=y) for x in range(0, 80, 2))
    for i in range(num_steps):
        dms = sc.dynamic_map_states.add()
        st = womd_proto.message_class("TrafficSignalLaneState")
        state = STOP if i < 40 else CAUTION if i < 50 else GO  # the enum order is SIGNAL_STATES'
        dms.lane_states.append(st(lane=7, state=state, stop_point=womd_proto.MapPoint(x=30.0, y=0.0)))
        if i >= 20:
            dms.lane_states.append(st(lane=8, state=ARROW_GO, stop_point=womd_proto.MapPoint(x=30.0, y=3.5)))
        if i == 60:
            dms.lane_states.append(st(lane=9, state=STOP, stop_point=womd_proto.MapPoint(x=31.0, y=-3.5)))
    return sc.SerializeToString()


def scenarionet_with_lights(num_steps: int = 60) -> dict:
    """A ScenarioNet scenario dict as the converters write it: the ego track, one lane and
    two traffic lights (MetaDrive strings; one WOMD name; None where unobserved)."""
    t = np.arange(num_steps) * 0.1
    pos = np.stack([5.0 * t, np.zeros(num_steps), np.zeros(num_steps)], -1)
    states = ["TRAFFIC_LIGHT_RED"] * 20 + ["TRAFFIC_LIGHT_YELLOW"] * 5 + ["TRAFFIC_LIGHT_GREEN"] * (num_steps - 25)
    states[0] = None
    return {
        "id": "sn-lights", "length": num_steps,
        "metadata": {"sdc_id": "ego", "sample_rate": 0.1, "ts": t},
        "tracks": {"ego": {"type": "VEHICLE", "state": {
            "position": pos, "heading": np.zeros(num_steps), "velocity": np.tile([5.0, 0.0], (num_steps, 1)),
            "length": np.full(num_steps, 4.5), "width": np.full(num_steps, 2.0), "valid": np.ones(num_steps)}}},
        "map_features": {"77": {"type": "LANE_SURFACE_STREET", "polyline": np.stack([np.arange(0, 60.0, 2),
                                                                                       np.zeros(30)], -1)}},
        "dynamic_map_states": {
            "77": {"type": "TRAFFIC_LIGHT", "state": {"object_state": states}, "lane": 77,
                   "stop_point": np.array([20.0, 0.0, 0.0], np.float32),
                   "metadata": {"track_length": num_steps, "type": "TRAFFIC_LIGHT", "object_id": "77"}},
            "91": {"type": "TRAFFIC_LIGHT", "state": {"object_state": ["LANE_STATE_ARROW_STOP"] * num_steps},
                   "lane": "91", "stop_point": [21.0, 3.5],
                   "metadata": {"track_length": num_steps, "type": "TRAFFIC_LIGHT", "object_id": "91"}},
            "never": {"type": "TRAFFIC_LIGHT", "state": {"object_state": [None] * num_steps}, "lane": "5",
                      "stop_point": None, "metadata": {}},  # nuPlan's converter: a light it never saw
        },
    }


def test_womd_lane_states_become_signals():
    clip = womd.read_scenario(womd_with_signals())
    got = {s.signal_id: s for s in clip.signals}
    assert sorted(got) == ["7", "8", "9"]
    s7, s8, s9 = got["7"], got["8"], got["9"]
    assert (s7.lane_id, s7.stop_x, s7.stop_y) == ("lane_center_7", 30.0, 0.0)
    assert s7.state.tolist() == [STOP] * 40 + [CAUTION] * 10 + [GO] * 41
    assert s8.lane_id == "lane_center_8" and s8.state.tolist() == [0] * 20 + [ARROW_GO] * 71
    assert s8.classes().tolist() == [0] * 20 + [3] * 71  # an arrow counts as its colour
    assert s9.lane_id == "" and s9.state.tolist() == [0] * 60 + [STOP] + [0] * 30  # lane not in the map


def test_scenarionet_traffic_lights_become_signals(tmp_path):
    (tmp_path / "s.pkl").write_bytes(pickle.dumps(scenarionet_with_lights(), protocol=4))
    clip = scenarionet.read_scenario(tmp_path / "s.pkl")
    got = {s.signal_id: s for s in clip.signals}
    assert sorted(got) == ["77", "91"]  # the light without a stop point is left out
    assert got["77"].lane_id == "lane_77" and (got["77"].stop_x, got["77"].stop_y) == (20.0, 0.0)
    assert got["77"].state.tolist() == [0] + [STOP] * 19 + [CAUTION] * 5 + [GO] * 35
    assert got["91"].lane_id == "" and got["91"].state.tolist() == [SIGNAL_STATES.index("arrow_stop")] * 60


def test_scenarionet_bad_light_is_one_line(tmp_path):
    sc = scenarionet_with_lights()
    sc["dynamic_map_states"]["77"]["state"]["object_state"][5] = "PURPLE"
    (tmp_path / "s.pkl").write_bytes(pickle.dumps(sc, protocol=4))
    with pytest.raises(Rad2InputError) as e:
        scenarionet.read_scenario(tmp_path / "s.pkl")
    assert "PURPLE" in e.value.message and e.value.field == "dynamic_map_states.77.state.object_state"
    sc["dynamic_map_states"]["77"]["state"]["object_state"] = ["TRAFFIC_LIGHT_RED"] * 7
    (tmp_path / "s.pkl").write_bytes(pickle.dumps(sc, protocol=4))
    with pytest.raises(Rad2InputError, match="must list 60 states"):
        scenarionet.read_scenario(tmp_path / "s.pkl")


def test_hold_states_resamples_by_last_observation():
    # 2 Hz source onto 10 Hz: each grid step keeps the state last observed
    times = np.array([0.0, 0.5, 1.0])
    assert hold_states(times, np.array([[1, 3, 2]]), 0.1).tolist() == [[1] * 5 + [3] * 5 + [2]]


def test_signals_table_round_trip_and_verify(rad2_home, tmp_path):
    (tmp_path / "lights.tfrecord").write_bytes(_tfrecord(womd_with_signals(), womd_with_signals(scenario_id="b")))
    res = runner.invoke(app, ["ingest", "womd", str(tmp_path / "lights.tfrecord"), "--name", "lights"])
    assert res.exit_code == 0, res.output
    ds = open_dataset("lights")
    assert ds.tables == ("clips", "tracks", "map", "signals")
    assert ds.manifest["row_counts"]["signals"] == 6 and "signals" in ds.manifest["table_hashes"]
    t = pq.read_table(ds.path / "signals.parquet")
    assert t.schema.field("state").type == pa.list_(pa.int8()) and t.num_rows == 6
    back = {s.signal_id: s for s in ds.clip("b").signals}
    want = {s.signal_id: s for s in womd.read_scenario(womd_with_signals()).signals}
    for k, s in want.items():
        assert np.array_equal(back[k].state, s.state) and back[k].lane_id == s.lane_id
    assert all(c.status == "intact" for c in verify_version(ds.path, deep=True))
    ds.verify()
    res = runner.invoke(app, ["datasets", "verify", "lights"])
    assert res.exit_code == 0 and "signals.parquet" in res.output


def test_chunks_without_signals_get_empty_row_groups(tmp_path, clip_factory):
    plain = [clip_factory(f"p{i}") for i in range(3)]
    lit = womd.read_scenario(womd_with_signals())
    ds = write_dataset("mixed", plain + [lit], source="test", root=tmp_path, chunk_clips=2)
    f = pq.ParquetFile(ds.path / "signals.parquet")
    assert [f.metadata.row_group(i).num_rows for i in range(f.metadata.num_row_groups)] == [0, 3]
    assert [len(c.signals) for c in ds.clips()] == [0, 0, 0, 3]
    assert all(c.status == "intact" for c in verify_version(ds.path, deep=True))


def test_no_signals_no_table_and_the_same_version(tmp_path, clip_factory):
    """A dataset without signals has no signals.parquet and the hash it had before the table
    existed: the version over the three clip tables only."""
    import hashlib

    from rad2cli.data.layout import hash_table
    from rad2cli.data.schema import clips_to_tables

    clips = [clip_factory(f"p{i}") for i in range(3)]
    ds = write_dataset("plain", clips, source="test", root=tmp_path, chunk_clips=8)
    assert not (ds.path / "signals.parquet").exists() and ds.tables == ("clips", "tracks", "map")
    assert set(ds.manifest["row_counts"]) == {"clips", "tracks", "map"}
    tabs = clips_to_tables(clips)
    top = hashlib.sha256()
    for t in ("clips", "tracks", "map"):
        h = hashlib.sha256()
        hash_table(h, tabs[t])
        top.update(h.digest())
    assert ds.version == top.hexdigest()[:12]


def test_bad_value_in_signals_parquet_names_file_clip_field(rad2_home, tmp_path):
    (tmp_path / "l.tfrecord").write_bytes(_tfrecord(womd_with_signals()))
    assert runner.invoke(app, ["ingest", "womd", str(tmp_path / "l.tfrecord"), "--name", "lights"]).exit_code == 0
    ds = open_dataset("lights")
    p = ds.path / "signals.parquet"
    t = pq.read_table(p).to_pydict()
    t["state"][0] = [12] * 91  # no such state
    pq.write_table(pa.table(t, schema=pq.read_schema(p)), p)
    m = json.loads((ds.path / "manifest.json").read_text())
    res = runner.invoke(app, ["sim", "run", "--dataset", "lights", "--planner", "constant_velocity"])
    assert res.exit_code == 2, res.output
    line = " ".join(res.output.split())
    assert "signals.parquet" in line and "lights" in line and "state" in line and "12" in line
    assert m["row_counts"]["signals"] == 3


def test_real_samples_have_no_signals(shared_data, tmp_path):
    """None of the real samples records signal states: the WOMD record's 91 dynamic map
    states list no lane, the six nuScenes pickles have empty dynamic_map_states (nuScenes
    has no signal states), AV2 motion forecasting has no such field. Their datasets get no
    signals table ("no signals recorded")."""
    clips = list(womd.read(shared_data / "womd")) + list(scenarionet.read(shared_data / "scenarionet"))
    assert len(clips) == 7 and all(c.signals == () for c in clips)
    ds = write_dataset("real", clips, source="test", root=tmp_path)
    assert not (ds.path / "signals.parquet").exists() and "signals" not in ds.manifest["table_hashes"]


def test_show_and_merge_carry_signals(rad2_home, tmp_path, clip_factory):
    (tmp_path / "l.tfrecord").write_bytes(_tfrecord(womd_with_signals()))
    assert runner.invoke(app, ["ingest", "womd", str(tmp_path / "l.tfrecord"), "--name", "lights"]).exit_code == 0
    write_dataset("plain", [clip_factory("p0")], source="test")
    res = runner.invoke(app, ["datasets", "show", "lights"])
    assert res.exit_code == 0 and "3 traffic signals" in res.output
    assert "no traffic signals recorded" in runner.invoke(app, ["datasets", "show", "plain"]).output
    res = runner.invoke(app, ["datasets", "merge", "plain", "lights", "--name", "both"])
    assert res.exit_code == 0, res.output
    both = open_dataset("both")
    assert both.manifest["row_counts"]["signals"] == 3
    assert {c.clip_id: len(c.signals) for c in both.clips()} == {"p0": 0, "lights": 3}
