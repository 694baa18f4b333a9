"""Test helpers for the log sources: where the real samples are, WOMD records built byte by
byte (protobuf wire format and TFRecord framing), records with traffic signals in the WOMD
and ScenarioNet formats, and the one-line-error check on a reader."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest

from rad2cli.data.clip import SIGNAL_STATES
from rad2cli.data.sources import womd, womd_proto
from rad2cli.errors import Rad2InputError

STOP, CAUTION, GO = (SIGNAL_STATES.index(s) for s in ("stop", "caution", "go"))
ARROW_GO = SIGNAL_STATES.index("arrow_go")


def shared_data() -> Path:
    """The real samples' folder (``../shared/data`` or ``$RAD2_SHARED_DATA``), present or not."""
    env = os.environ.get("RAD2_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data"


def need_sample(sub: str, what: str) -> Path:
    """``shared_data() / sub``, or skip the test naming what is missing."""
    folder = shared_data() / sub
    if not folder.exists():
        pytest.skip(f"real {what} sample not found at {folder} (needs ../shared/data or $RAD2_SHARED_DATA)")
    return folder


def raises_one_line(reader, path, *needles) -> str:
    """``list(reader(path))`` raises a one-line Rad2InputError holding every needle."""
    with pytest.raises(Rad2InputError) as err:
        list(reader(path))
    msg = str(err.value)
    assert "\n" not in msg
    for needle in needles:
        assert str(needle) in msg, (needle, msg)
    return msg


# --- WOMD records, byte by byte ------------------------------------------------------

def varint(n: int) -> bytes:
    n &= (1 << 64) - 1
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def field(num: int, wt: int, payload: bytes) -> bytes:
    """One protobuf field: key, then the payload (length-prefixed for wire type 2)."""
    key = varint(num << 3 | wt)
    return key + (varint(len(payload)) + payload if wt == 2 else payload)


def scenario_record(num_steps=60, sdc=0, nan_at=None, packed_times=True) -> bytes:
    """A minimal Scenario: two tracks driving along +x, one lane, one crosswalk."""
    times = [0.1 * i for i in range(num_steps)]
    msg = (field(1, 2, struct.pack(f"<{num_steps}d", *times)) if packed_times
           else b"".join(field(1, 1, struct.pack("<d", t)) for t in times))
    for k in range(2):
        states = b""
        for i in range(num_steps):
            x = float("nan") if nan_at == (k, i) else 5.0 * 0.1 * i + 10 * k
            st = (field(2, 1, struct.pack("<d", x)) + field(3, 1, struct.pack("<d", 0.0))
                  + b"".join(field(n, 5, struct.pack("<f", v))
                             for n, v in ((5, 4.0), (6, 1.8), (8, 0.0), (9, 5.0), (10, 0.0)))
                  + field(11, 0, varint(1)))
            states += field(3, 2, st)
        msg += field(2, 2, field(1, 0, varint(100 + k)) + field(2, 0, varint(1)) + states)
    msg += field(5, 2, b"synthetic-scenario") + field(6, 0, varint(sdc))
    point = lambda x, y: field(1, 1, struct.pack("<d", x)) + field(2, 1, struct.pack("<d", y))
    lane = b"".join(field(8, 2, point(float(x), 0.0)) for x in range(60))
    msg += field(8, 2, field(1, 0, varint(7)) + field(3, 2, field(2, 0, varint(2)) + lane))
    cw = b"".join(field(1, 2, point(x, y)) for x, y in ((20, -3), (22, -3), (22, 3), (20, 3)))
    msg += field(8, 2, field(1, 0, varint(8)) + field(8, 2, cw))
    return msg


def tfrecord(*payloads: bytes) -> bytes:
    """Payloads framed as a TFRecord file (length, masked CRC-32C of it, payload, its CRC)."""
    out = b""
    for p in payloads:
        header = struct.pack("<Q", len(p))
        out += header + struct.pack("<I", womd.masked_crc(header)) + p + struct.pack("<I", womd.masked_crc(p))
    return out


# --- records with traffic signals ------------------------------------------------------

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
