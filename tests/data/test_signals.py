"""The ``signals`` table (``data/signals``): state names and indices, states held onto the
grid, a clip's signals checked, rows ↔ signals, the lane heading at a stop point; WOMD
records with signals → the table → clips again; bad values; datasets without signals keep
their version; the real samples carry none. (Each source's own decoding of its signal
records: ``tests/data/sources/test_womd.py``, ``test_scenarionet.py``.)"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from source_records import tfrecord, womd_with_signals
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.data import signals as sig
from rad2cli.data.clip import SIGNAL_STATES, TrafficSignal
from rad2cli.data.signals import hold_states
from rad2cli.data.sources import scenarionet, womd
from rad2cli.data.store import open_dataset, write_dataset
from rad2cli.data.verify import verify_version
from rad2cli.errors import Rad2InputError

runner = CliRunner()


def test_hold_states_resamples_by_last_observation():
    # 2 Hz source onto 10 Hz: each grid step keeps the state last observed
    times = np.array([0.0, 0.5, 1.0])
    assert hold_states(times, np.array([[1, 3, 2]]), 0.1).tolist() == [[1] * 5 + [3] * 5 + [2]]


def test_state_names_map_to_the_womd_enum_and_metadrive_lights():
    assert sig.state_index("LANE_STATE_ARROW_GO") == SIGNAL_STATES.index("arrow_go") == 6
    assert sig.state_index(b"LANE_STATE_FLASHING_CAUTION") == 8
    assert [sig.state_index(f"TRAFFIC_LIGHT_{c}") for c in ("UNKNOWN", "RED", "YELLOW", "GREEN")] == [0, 1, 2, 3]
    assert sig.state_index(None) == 0
    with pytest.raises(Rad2InputError, match="unknown traffic-light state 'BLUE'") as e:
        sig.state_index("BLUE", file="f.pkl", clip="c", field="dynamic_map_states.1")
    assert (e.value.file, e.value.clip, e.value.field) == ("f.pkl", "c", "dynamic_map_states.1")


def test_hold_states_keeps_an_on_grid_source_and_takes_several_signals():
    times = np.arange(5) * 0.1 + 3.0  # already 10 Hz, starting at 3 s
    st = np.array([[0, 1, 1, 2, 3], [6, 6, 6, 6, 0]])
    assert hold_states(times, st, 0.1).tolist() == st.tolist()
    assert hold_states(np.array([0.0, 0.25]), np.array([4, 5]), 0.1).tolist() == [[4, 4, 4]]  # 0.2 s still holds 4


def _lit(clip, *signals):
    return type(clip)(**{**clip.__dict__, "signals": tuple(signals)})


def _signal(sid="7", state=None, **kw):
    return TrafficSignal(sid, kw.pop("lane_id", "lane0"), kw.pop("stop_x", 30.0), kw.pop("stop_y", 0.0),
                         np.full(81, 3, np.int8) if state is None else state)


@pytest.mark.parametrize("signals, field, msg", [
    ((_signal(""),), "signal_id", "empty signal id"),
    ((_signal("7"), _signal("7")), "signal_id", "duplicate signal id '7'"),
    ((_signal(lane_id=5),), "lane_id", "lane id is not a string"),
    ((_signal(stop_y=float("nan")),), "stop_y", "NaN or infinite stop point"),
    ((_signal(state=np.zeros(80, np.int8)),), "state", "80 states for 81 steps"),
    ((_signal(state=np.full(81, 9, np.int8)),), "state", r"state 9 outside 0\.\.8"),
    ((_signal(state=np.full(81, -1, np.int8)),), "state", "state -1 outside"),
])
def test_check_signals_names_clip_and_field(clip_factory, signals, field, msg):
    sig.check_signals(_lit(clip_factory("c3"), _signal("a"), _signal("b")))
    with pytest.raises(Rad2InputError, match=msg) as e:
        sig.check_signals(_lit(clip_factory("c3"), *signals), file="signals.parquet")
    assert (e.value.file, e.value.clip, e.value.field) == ("signals.parquet", "c3", field)


def test_signals_to_table_and_back(clip_factory):
    a = _lit(clip_factory("a"), _signal("7", stop_x=1.5), _signal("8", lane_id=""))
    b = clip_factory("b")
    t = sig.signals_to_table([a, b])
    assert t.schema == sig.SIGNALS_SCHEMA and t["clip_id"].to_pylist() == ["a", "a"]
    assert t["stop_x"].to_pylist() == [1.5, 30.0] and t["lane_id"].to_pylist() == ["lane0", ""]
    assert sig.any_signals([b, a]) and not sig.any_signals([b])
    back = sig.rows_to_signals(t.to_pandas(), "a")
    assert [(s.signal_id, s.lane_id, s.stop_x) for s in back] == [("7", "lane0", 1.5), ("8", "", 30.0)]
    assert back[0].state.dtype == np.int8 and back[0].state.tolist() == [3] * 81
    assert sig.rows_to_signals(None, "a") == () and sig.rows_to_signals(t.to_pandas().iloc[:0], "a") == ()
    rows = t.to_pandas()
    rows.loc[1, "lane_id"] = None
    with pytest.raises(Rad2InputError, match="null value") as e:
        sig.rows_to_signals(rows, "a", file="signals.parquet")
    assert (e.value.clip, e.value.field) == ("a", "lane_id")


def test_lane_heading_at_the_stop_point(clip_factory):
    c = clip_factory()
    assert sig.lane_heading(c, _signal(lane_id="lane0")) == pytest.approx(0.0)
    assert np.isnan(sig.lane_heading(c, _signal(lane_id="")))  # the map lacks the lane
    assert np.isnan(sig.lane_heading(c, _signal(lane_id="b0")))  # a boundary, not a lane centre
    xs = np.array([0.0, 0.0, 0.0])
    north = type(c)(**{**c.__dict__, "map": (type(c.map[0])("n", "lane_center", xs, np.array([0.0, 5.0, 10.0])),)})
    assert sig.lane_heading(north, _signal(lane_id="n", stop_x=0.0, stop_y=10.0)) == pytest.approx(np.pi / 2)


def test_signals_table_round_trip_and_verify(rad2_home, tmp_path):
    (tmp_path / "lights.tfrecord").write_bytes(tfrecord(womd_with_signals(), womd_with_signals(scenario_id="b")))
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
    (tmp_path / "l.tfrecord").write_bytes(tfrecord(womd_with_signals()))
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
    (tmp_path / "l.tfrecord").write_bytes(tfrecord(womd_with_signals()))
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
