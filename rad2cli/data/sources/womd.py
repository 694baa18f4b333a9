"""Waymo Open Motion Dataset scenario TFRecords → Clips, without TensorFlow or protobuf.

Two layers: the TFRecord framing (u64 length, masked CRC-32C of the length, payload,
masked CRC-32C of the payload) and a minimal protobuf wire-format reader that decodes
the few ``waymo.open_dataset.Scenario`` fields we use (numbers from scenario.proto /
map.proto). WOMD has no drivable-area polygons, so none are emitted.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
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


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli) of ``data``; pure Python, ~0.1-0.3 s per MB."""
    crc, table = 0xFFFFFFFF, _CRC_TABLE
    for b in data:
        crc = table[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def masked_crc(data: bytes) -> int:
    """TFRecord's masked CRC: rotate right by 15 and add a constant (mod 2^32)."""
    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def tfrecord_payloads(file: Path, *, verify_data_crc: bool = True) -> Iterator[bytes]:
    """The record payloads of a TFRecord file, in order.

    Always checks the length field's CRC and that every record is complete; the payload
    CRC only when ``verify_data_crc`` (pure-Python CRC is slow on multi-GB shards).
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


# --- protobuf wire format ----------------------------------------------------------


class WireError(ValueError):
    """Malformed protobuf bytes."""


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if i >= len(buf):
            raise WireError("varint runs past the end")
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, i
        shift += 7
        if shift > 63:
            raise WireError("varint longer than 10 bytes")


def fields(buf: bytes) -> Iterator[tuple[int, int, object]]:
    """(field number, wire type, value) of a serialized message. Values: int for varint,
    bytes (8 or 4 raw bytes) for fixed64/fixed32, bytes for length-delimited."""
    i, n = 0, len(buf)
    while i < n:
        key, i = _varint(buf, i)
        num, wt = key >> 3, key & 7
        if num == 0:
            raise WireError("field number 0")
        if wt == 0:
            val, i = _varint(buf, i)
        elif wt == 1:
            val, i = buf[i:i + 8], i + 8
        elif wt == 5:
            val, i = buf[i:i + 4], i + 4
        elif wt == 2:
            ln, i = _varint(buf, i)
            val, i = buf[i:i + ln], i + ln
        else:  # 3/4 are deprecated groups, 6/7 invalid: none occur in WOMD
            raise WireError(f"unsupported wire type {wt}")
        if i > n:
            raise WireError(f"field {num} runs past the end")
        yield num, wt, val


@dataclass(frozen=True)
class Message:
    """A decoded message: field number → values in order (raw, see :func:`fields`)."""

    raw: dict[int, list[tuple[int, object]]]

    @staticmethod
    def parse(buf: bytes) -> Message:
        raw: dict[int, list[tuple[int, object]]] = {}
        for num, wt, val in fields(buf):
            raw.setdefault(num, []).append((wt, val))
        return Message(raw)

    def messages(self, num: int) -> list[Message]:
        return [Message.parse(v) for wt, v in self.raw.get(num, []) if wt == 2]

    def message(self, num: int) -> Message | None:
        msgs = self.messages(num)
        return msgs[-1] if msgs else None  # proto: last one wins (merge is not needed here)

    def ints(self, num: int) -> list[int]:
        """Repeated or single varint field, packed or not (two's complement for negatives)."""
        out: list[int] = []
        for wt, v in self.raw.get(num, []):
            if wt == 0:
                out.append(v)
            elif wt == 2:  # packed
                i = 0
                while i < len(v):
                    x, i = _varint(v, i)
                    out.append(x)
        return [x - (1 << 64) if x >= 1 << 63 else x for x in out]

    def int(self, num: int, default: int = 0) -> int:
        vals = self.ints(num)
        return vals[-1] if vals else default

    def floats(self, num: int, fmt: str) -> list[float]:
        """Repeated/single fixed field: fmt 'd' (double, fixed64) or 'f' (float, fixed32)."""
        size, wire = (8, 1) if fmt == "d" else (4, 5)
        out: list[float] = []
        for wt, v in self.raw.get(num, []):
            if wt == wire and len(v) == size:
                out.append(struct.unpack("<" + fmt, v)[0])
            elif wt == 2:  # packed
                if len(v) % size:
                    raise WireError(f"packed field {num} length {len(v)} is not a multiple of {size}")
                out.extend(struct.unpack(f"<{len(v) // size}{fmt}", v))
            else:
                raise WireError(f"field {num} has wire type {wt}, expected {wire}")
        return out

    def float(self, num: int, fmt: str, default: float = 0.0) -> float:
        vals = self.floats(num, fmt)
        return vals[-1] if vals else default

    def string(self, num: int, default: str = "") -> str:
        vals = [v for wt, v in self.raw.get(num, []) if wt == 2]
        return vals[-1].decode("utf-8", "replace") if vals else default


# --- Scenario → Clip ---------------------------------------------------------------

# Scenario fields
_TIMESTAMPS, _TRACKS, _SCENARIO_ID, _SDC_INDEX, _MAP_FEATURES = 1, 2, 5, 6, 8
# Track fields
_TRACK_ID, _OBJECT_TYPE, _STATES = 1, 2, 3
# ObjectState fields: number → (our name, fixed format)
_STATE_FIELDS = {2: ("x", "d"), 3: ("y", "d"), 5: ("length", "f"), 6: ("width", "f"), 8: ("yaw", "f"),
                 9: ("vx", "f"), 10: ("vy", "f")}
_STATE_VALID = 11
# MapFeature: 1 id, then the kind's sub-message; polyline/polygon field inside it.
_MAP_KINDS = {3: ("lane_center", 8), 4: ("lane_boundary", 2), 5: ("road_edge", 2), 8: ("crosswalk", 1)}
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
    try:
        sc = Message.parse(payload)
        clip_id = sc.string(_SCENARIO_ID) or f"record{record}"
        times = np.asarray(sc.floats(_TIMESTAMPS, "d"), float)
        tracks = sc.messages(_TRACKS)
        sdc = sc.int(_SDC_INDEX, -1)
        ids, kinds, rows, valid = [], [], [], []
        for k, tr in enumerate(tracks):
            kind, (dl, dw) = common.kind_and_size(common.WOMD_TYPES, tr.int(_OBJECT_TYPE))
            states = tr.messages(_STATES)
            arr = np.zeros((len(_STATE_FIELDS), len(states)))
            ok = np.zeros(len(states), bool)
            for t, st in enumerate(states):
                for j, (num, (_, fmt)) in enumerate(_STATE_FIELDS.items()):
                    arr[j, t] = st.float(num, fmt)
                ok[t] = bool(st.int(_STATE_VALID))
            ids.append(str(tr.int(_TRACK_ID)))
            kinds.append(kind)
            rows.append(arr)
            valid.append(ok)
        map_elements = _read_map(sc, file, clip_id)
    except WireError as err:
        raise Rad2InputError(f"womd: corrupt Scenario protobuf in record {record}: {err}", file=file,
                             field=f"record {record}") from None
    if not tracks:
        raise Rad2InputError("womd: scenario has no tracks", file=file, clip=clip_id, field="tracks")
    if not 0 <= sdc < len(tracks):
        raise Rad2InputError(f"womd: sdc_track_index {sdc} outside 0..{len(tracks) - 1}", file=file, clip=clip_id,
                             field="sdc_track_index")
    lengths = {r.shape[1] for r in rows}
    if lengths != {times.size}:
        raise Rad2InputError(f"womd: tracks have {sorted(lengths)} states for {times.size} timestamps", file=file,
                             clip=clip_id, field="states")
    stack = np.stack(rows)  # (N, F, T)
    flds = {name: stack[:, j] for j, (name, _) in enumerate(_STATE_FIELDS.values())}
    return common.build_clip(
        file=file, clip_id=clip_id, source=SOURCE, ego_track_id=ids[sdc], track_ids=ids, kinds=kinds,
        times=times, fields=flds, valid=np.stack(valid), map_elements=map_elements, field_names=_FIELD_NAMES,
    )


def _read_map(sc: Message, file: object, clip_id: str) -> list[MapElement]:
    """Lanes (centre polylines), road lines, road edges and crosswalks (closed outlines)."""
    out: list[MapElement] = []
    for feat in sc.messages(_MAP_FEATURES):
        fid = feat.int(1)
        for num, (kind, pts_field) in _MAP_KINDS.items():
            sub = feat.message(num)
            if sub is None:
                continue
            pts = sub.messages(pts_field)
            if not pts:
                continue
            xs = np.asarray([p.float(1, "d") for p in pts])
            ys = np.asarray([p.float(2, "d") for p in pts])
            if kind == "crosswalk":
                xs, ys = common.close_ring(xs, ys, repeat_first=True)
            out.append(MapElement(f"{kind}_{fid}", kind, xs, ys))
    return out
