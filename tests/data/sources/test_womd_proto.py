"""The WOMD message classes built from the public protos (``womd_proto``): field numbers and
types as in scenario.proto / map.proto, messages built with the classes decode, proto2
defaults and unknown fields (the TFRecord framing and its CRC: ``test_womd.py``)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from source_records import field, scenario_record, varint

from rad2cli.data.sources import womd, womd_proto


def test_schema_matches_the_public_protos():
    sc = womd_proto.Scenario.DESCRIPTOR
    numbers = {f.name: f.number for f in sc.fields}
    assert numbers == {"scenario_id": 5, "timestamps_seconds": 1, "current_time_index": 10, "tracks": 2,
                       "dynamic_map_states": 7, "map_features": 8, "sdc_track_index": 6,
                       "objects_of_interest": 4, "tracks_to_predict": 11}
    state = womd_proto.ObjectState.DESCRIPTOR
    assert [(f.name, f.number) for f in state.fields][:3] == [("center_x", 2), ("center_y", 3), ("center_z", 4)]
    assert state.fields_by_name["heading"].type == state.fields_by_name["heading"].TYPE_FLOAT
    track = womd_proto.Track.DESCRIPTOR
    assert track.enum_types_by_name["ObjectType"].values_by_name["TYPE_CYCLIST"].number == 3
    feat = womd_proto.MapFeature.DESCRIPTOR
    assert [f.name for f in feat.oneofs_by_name["feature_data"].fields] == [
        "lane", "road_line", "road_edge", "stop_sign", "crosswalk", "speed_bump", "driveway"]
    lane = womd_proto.message_class("LaneCenter").DESCRIPTOR
    assert lane.fields_by_name["polyline"].number == 8 and lane.fields_by_name["exit_lanes"].GetOptions().packed


def _built_scenario(num_steps: int = 60) -> bytes:
    """A Scenario made with the message classes: two tracks along +x, one lane, one road edge."""
    sc = womd_proto.Scenario(scenario_id="built", sdc_track_index=1, current_time_index=10)
    sc.timestamps_seconds.extend(0.1 * i for i in range(num_steps))
    for k in range(2):
        tr = sc.tracks.add(id=40 + k, object_type=womd_proto.Track.TYPE_VEHICLE)
        for i in range(num_steps):
            st = tr.states.add(center_x=10.0 * k + 0.5 * i, center_y=3.0 * k, length=4.2, width=1.9,
                               velocity_x=5.0, valid=True)
            if k == 0 and i == 7:
                st.valid = False
    lane = sc.map_features.add(id=3).lane
    lane.polyline.extend(womd_proto.MapPoint(x=float(x), y=0.0) for x in range(0, 60, 2))
    lane.exit_lanes.extend([4, 5])
    edge = sc.map_features.add(id=9).road_edge
    edge.polyline.extend(womd_proto.MapPoint(x=float(x), y=-5.0) for x in range(0, 60, 5))
    sc.map_features.add(id=11).stop_sign.lane.append(3)  # a kind the clip does not keep
    return sc.SerializeToString()


def test_messages_built_with_the_classes_decode():
    c = womd.read_scenario(_built_scenario())
    assert c.clip_id == "built" and c.ego_track_id == "41" and list(c.track_ids) == ["40", "41"]
    assert c.num_steps == 60 and c.x[1, 10] == pytest.approx(15.0) and c.y[1, 10] == pytest.approx(3.0)
    assert c.length[0, 0] == pytest.approx(4.2) and c.vx[1, 3] == pytest.approx(5.0)
    assert not c.valid[0, 7] and c.valid[0, 6] and c.x[0, 7] == 0.0
    assert sorted(m.element_id for m in c.map) == ["lane_center_3", "road_edge_9", "route"]


def test_proto2_defaults_and_unknown_fields():
    base = womd.read_scenario(scenario_record())
    # Unknown fields at every level (a future Scenario field, lidar 12, an ObjectState extra)
    # are skipped by the library; the clip is unchanged.
    extra = (scenario_record() + field(12, 2, b"\x08\x01lidar") + field(99, 0, varint(7))
             + field(9, 5, struct.pack("<f", 1.0)))
    same = womd.read_scenario(extra)
    assert np.array_equal(same.x, base.x) and np.array_equal(same.valid, base.valid)
    # proto2 defaults: a state with only its centre set has heading 0 and is not valid.
    state = field(2, 1, struct.pack("<d", 1.0)) + field(3, 1, struct.pack("<d", 2.0))
    st = womd_proto.ObjectState.FromString(state)
    assert st.heading == 0.0 and st.valid is False and not st.HasField("heading")
