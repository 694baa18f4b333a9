"""Waymo Open Motion Dataset scenario TFRecords → Clips, without TensorFlow.

Two layers: the TFRecord framing (u64 length, masked CRC-32C of the length, payload,
masked CRC-32C of the payload; CRC-32C by ``google-crc32c``, a pure-Python fallback when
the wheel is missing) and the ``waymo.open_dataset.Scenario`` message, decoded by the
``protobuf`` library with classes built from the public schema
(:mod:`rad2cli.data.sources.womd_proto`). WOMD has no drivable-area polygons, so none
are emitted. Traffic signals come from ``dynamic_map_states`` (one per step, each a list of
``TrafficSignalLaneState``: lane, state, stop point): a signal per controlled lane, its
state 0 ("unknown") at the steps that do not list it.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from rad2cli.data.clip import Clip, MapElement
from rad2cli.data.sources import common
from rad2cli.errors import Rad2InputError

SOURCE = "womd"

# --- TFRecord framing --------------------------------------------------------------


def _crc32c_table() -> tuple[int, ...]:
    poly, table = 0x82F63B78, []  # Castagnoli, reflected
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ poly if c & 1 else c >> 1
        table.append(c)
    return tuple(table)


_CRC_TABLE = _crc32c_table()


def crc32c_python(data: bytes) -> int:
    """CRC-32C (Castagnoli) of ``data`` in pure Python (~0.1 s per MB): the fallback."""
    crc, table = 0xFFFFFFFF, _CRC_TABLE
    for b in data:
        crc = table[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


try:
    import google_crc32c as _google_crc32c
except ImportError:  # the wheel is missing: slow but correct
    _google_crc32c = None


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli) of ``data``: ``google-crc32c`` (C, GB/s) when installed."""
    if _google_crc32c is not None:
        return int(_google_crc32c.value(bytes(data)))
    return crc32c_python(data)


def masked_crc(data: bytes) -> int:
    """TFRecord's masked CRC: rotate right by 15 and add a constant (mod 2^32)."""
    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def tfrecord_payloads(file: Path, *, verify_data_crc: bool = True) -> Iterator[bytes]:
    """The record payloads of a TFRecord file, in order.

    Always checks the length field's CRC and that every record is complete; the payload
    CRC only when ``verify_data_crc`` (``rad2 ingest womd --no-verify-crc`` skips it).
    A bad record → Rad2InputError naming the file and the record index.
    """
    try:
        data = Path(file).read_bytes()
    except OSError as err:
        raise Rad2InputError(f"womd: cannot read TFRecord: {err.strerror or err}", file=file) from None
    pos, index = 0, 0
    while pos < len(data):
        where = f"record {index}"
        if len(data) - pos < 12:
            raise Rad2InputError(f"womd: truncated TFRecord header in {where}", file=file, field=where)
        header = data[pos:pos + 8]
        (length,) = struct.unpack("<Q", header)
        (len_crc,) = struct.unpack("<I", data[pos + 8:pos + 12])
        if masked_crc(header) != len_crc:
            raise Rad2InputError(f"womd: corrupt TFRecord length (CRC mismatch) in {where}", file=file, field=where)
        start, end = pos + 12, pos + 12 + length
        if end + 4 > len(data):
            raise Rad2InputError(
                f"womd: truncated TFRecord: {where} needs {length + 4} bytes, {max(0, len(data) - start)} left",
                file=file, field=where,
            )
        payload = data[start:end]
        if verify_data_crc:
            (data_crc,) = struct.unpack("<I", data[end:end + 4])
            if masked_crc(payload) != data_crc:
                raise Rad2InputError(f"womd: corrupt TFRecord payload (CRC mismatch) in {where}", file=file,
                                     field=where)
        yield payload
        pos, index = end + 4, index + 1


# --- Scenario → Clip ---------------------------------------------------------------

# ObjectState fields → our names, in the order of the (F, T) arrays.
_STATE_FIELDS = {"center_x": "x", "center_y": "y", "length": "length", "width": "width", "heading": "yaw",
                 "velocity_x": "vx", "velocity_y": "vy"}
# MapFeature oneof case → (our kind, the repeated MapPoint field inside it).
_MAP_KINDS = {"lane": ("lane_center", "polyline"), "road_line": ("lane_boundary", "polyline"),
              "road_edge": ("road_edge", "polyline"), "crosswalk": ("crosswalk", "polygon")}
_FIELD_NAMES = {"x": "center_x", "y": "center_y", "yaw": "heading", "vx": "velocity_x", "vy": "velocity_y",
                "length": "length", "width": "width", "time": "timestamps_seconds", "track_id": "sdc_track_index",
                "valid": "valid"}


def read(path: Path, *, verify_data_crc: bool = True) -> Iterator[Clip]:
    """Clips of every Scenario record in the *.tfrecord* files at ``path`` (file or folder)."""
    for file in common.find_files(Path(path), ["*.tfrecord*"], SOURCE):
        for index, payload in enumerate(tfrecord_payloads(file, verify_data_crc=verify_data_crc)):
            yield read_scenario(payload, file=file, record=index)


def read_scenario(payload: bytes, *, file: object = None, record: int = 0) -> Clip:
    """One Clip from a serialized Scenario (record ``record`` of ``file``, for messages)."""
    from google.protobuf.message import DecodeError

    from rad2cli.data.sources.womd_proto import Scenario

    sc = Scenario()
    try:
        sc.ParseFromString(payload)
    except DecodeError as err:
        raise Rad2InputError(f"womd: corrupt Scenario protobuf in record {record}: {common.first_line(err)}", file=file,
                             field=f"record {record}") from None
    clip_id = sc.scenario_id or f"record{record}"
    times = np.asarray(sc.timestamps_seconds, float)
    tracks = sc.tracks
    if not tracks:
        raise Rad2InputError("womd: scenario has no tracks", file=file, clip=clip_id, field="tracks")
    sdc = sc.sdc_track_index if sc.HasField("sdc_track_index") else -1
    if not 0 <= sdc < len(tracks):
        raise Rad2InputError(f"womd: sdc_track_index {sdc} outside 0..{len(tracks) - 1}", file=file, clip=clip_id,
                             field="sdc_track_index")
    lengths = {len(tr.states) for tr in tracks}
    if lengths != {times.size}:
        raise Rad2InputError(f"womd: tracks have {sorted(lengths)} states for {times.size} timestamps", file=file,
                             clip=clip_id, field="states")
    ids = [str(tr.id) for tr in tracks]
    kinds = [common.kind_and_size(common.WOMD_TYPES, tr.object_type)[0] for tr in tracks]
    names = tuple(_STATE_FIELDS)
    # (N, T, F) state values and (N, T) validity; unset proto2 fields read as 0 / False.
    values = np.asarray([[[getattr(st, f) for f in names] for st in tr.states] for tr in tracks], float)
    valid = np.asarray([[st.valid for st in tr.states] for tr in tracks], bool).reshape(len(tracks), times.size)
    values = values.reshape(len(tracks), times.size, len(names))
    flds = {ours: values[:, :, j] for j, ours in enumerate(_STATE_FIELDS.values())}
    elems = _read_map(sc)
    return common.build_clip(
        file=file, clip_id=clip_id, source=SOURCE, ego_track_id=ids[sdc], track_ids=ids, kinds=kinds,
        times=times, fields=flds, valid=valid, map_elements=elems, field_names=_FIELD_NAMES,
        signals=_read_signals(sc, times.size, {m.element_id for m in elems}, file=file, clip=clip_id),
    )


def _read_signals(sc, num_steps: int, element_ids: set[str], *, file: object, clip: str) -> list[tuple]:
    """(signal id, lane element id, stop x, stop y, states (T,)) per lane the dynamic map
    states list. The stop point is the last one recorded; a state outside the enum is refused."""
    states: dict[str, np.ndarray] = {}
    stops: dict[str, tuple[float, float]] = {}
    for step, dms in enumerate(sc.dynamic_map_states[:num_steps]):
        for ls in dms.lane_states:
            key = str(ls.lane)
            if not 0 <= ls.state <= 8:
                raise Rad2InputError(f"womd: lane state {ls.state} outside 0..8", file=file, clip=clip,
                                     field=f"dynamic_map_states[{step}].lane_states.state")
            states.setdefault(key, np.zeros(num_steps, np.int8))[step] = ls.state
            stops[key] = (ls.stop_point.x, ls.stop_point.y)
    out = []
    for key, st in states.items():
        lane = f"lane_center_{key}"
        out.append((key, lane if lane in element_ids else "", *stops[key], st))
    return out


def _read_map(sc) -> list[MapElement]:
    """Lanes (centre polylines), road lines, road edges and crosswalks (closed outlines)."""
    out: list[MapElement] = []
    for feat in sc.map_features:
        case = feat.WhichOneof("feature_data")
        if case not in _MAP_KINDS:
            continue
        kind, points_field = _MAP_KINDS[case]
        pts = getattr(getattr(feat, case), points_field)
        if not pts:
            continue
        xs = np.asarray([p.x for p in pts], float)
        ys = np.asarray([p.y for p in pts], float)
        if kind == "crosswalk":
            xs, ys = common.close_ring(xs, ys, repeat_first=True)
        out.append(MapElement(f"{kind}_{feat.id}", kind, xs, ys))
    return out
