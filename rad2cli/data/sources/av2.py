"""Argoverse 2 motion-forecasting scenarios → Clips (sensor logs: see ``av2_sensor``).

A scenario folder holds ``scenario_<id>.parquet`` (long format, one row per track ×
timestep, 10 Hz) and ``log_map_archive_<id>.json`` (lane segments, drivable areas,
pedestrian crossings). The ``AV`` track is the ego. av2 has no object sizes: kind
defaults are used. A row present in the parquet is a valid observation (``observed``
only marks the forecasting history window).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from rad2cli.data.clip import Clip, MapElement
from rad2cli.data.sources import common
from rad2cli.errors import Rad2InputError

SOURCE = "av2"
EGO_TRACK_ID = "AV"
SOURCE_DT = 0.1  # s per av2 timestep
REQUIRED_COLUMNS = (
    "track_id", "object_type", "timestep", "position_x", "position_y", "heading", "velocity_x", "velocity_y",
)
FIELD_COLUMNS = {"x": "position_x", "y": "position_y", "yaw": "heading", "vx": "velocity_x", "vy": "velocity_y",
                 "time": "timestep", "track_id": "track_id"}


def read(path: Path) -> Iterator[Clip]:
    """Clips of every av2 log at ``path``: motion-forecasting scenarios (a scenario parquet,
    or scenario_*.parquet found recursively, with its log_map_archive_*.json beside it)
    and sensor-dataset logs (folders holding annotations.feather, read by
    :mod:`rad2cli.data.sources.av2_sensor`), in path order."""
    from rad2cli.data.sources import av2_sensor

    for file in common.find_files(Path(path), ["scenario_*.parquet", av2_sensor.ANNOTATIONS], SOURCE):
        if file.name == av2_sensor.ANNOTATIONS:
            yield av2_sensor.read_log(file.parent)
        else:
            yield read_scenario(file, _map_file(file))


def _map_file(parquet: Path) -> Path:
    sid = parquet.stem[len("scenario_"):]
    exact = parquet.parent / f"log_map_archive_{sid}.json"
    if exact.is_file():
        return exact
    maps = sorted(parquet.parent.glob("log_map_archive_*.json"))
    if len(maps) != 1:
        raise Rad2InputError("av2: expected one log_map_archive_*.json beside the scenario", file=parquet, clip=sid)
    return maps[0]


def read_scenario(parquet: Path, map_json: Path) -> Clip:
    """One Clip from a scenario parquet and its map JSON."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    clip_guess = parquet.stem[len("scenario_"):]
    try:
        table = pq.read_table(parquet)
    except (pa.ArrowException, OSError) as err:
        raise Rad2InputError(f"av2: unreadable parquet: {_first_line(err)}", file=parquet, clip=clip_guess) from None
    missing = [c for c in REQUIRED_COLUMNS if c not in table.column_names]
    if missing:
        raise Rad2InputError(f"av2: missing column {missing[0]}", file=parquet, clip=clip_guess, field=missing[0])
    cols = {c: table.column(c).to_numpy(zero_copy_only=False) for c in REQUIRED_COLUMNS}
    clip_id = clip_guess
    if "scenario_id" in table.column_names and table.num_rows:
        clip_id = str(table.column("scenario_id")[0].as_py())

    track_ids, inverse = np.unique(cols["track_id"].astype(str), return_inverse=True)
    steps = np.asarray(cols["timestep"])
    if steps.size == 0:
        raise Rad2InputError("av2: scenario has no rows", file=parquet, clip=clip_id)
    if steps.min() < 0:
        raise Rad2InputError("av2: negative timestep", file=parquet, clip=clip_id, field="timestep")
    n, t = track_ids.size, int(steps.max()) + 1
    fields = {}
    for ours, theirs in (("x", "position_x"), ("y", "position_y"), ("yaw", "heading"),
                         ("vx", "velocity_x"), ("vy", "velocity_y")):
        arr = np.zeros((n, t))
        arr[inverse, steps] = np.asarray(cols[theirs], dtype=float)
        fields[ours] = arr
    valid = np.zeros((n, t), dtype=bool)
    valid[inverse, steps] = True

    types = np.empty(n, dtype=object)
    types[inverse] = cols["object_type"].astype(str)
    kinds, sizes = zip(*(common.kind_and_size(common.AV2_TYPES, ty) for ty in types))
    sizes = np.asarray(sizes)
    fields["length"] = np.where(valid, sizes[:, :1], 0.0)
    fields["width"] = np.where(valid, sizes[:, 1:], 0.0)

    return common.build_clip(
        file=parquet, clip_id=clip_id, source=SOURCE, ego_track_id=EGO_TRACK_ID,
        track_ids=list(track_ids), kinds=list(kinds), times=np.arange(t) * SOURCE_DT,
        fields=fields, valid=valid, map_elements=read_map(map_json, clip_id), field_names=FIELD_COLUMNS,
    )


def read_map(map_json: Path, clip_id: str) -> list[MapElement]:
    """Map elements of an av2 log map archive: lane centres (stored centreline, else the
    mean of the resampled boundaries), deduplicated lane boundaries, drivable areas (as
    polygons and their outlines as road edges) and crosswalks (closed outlines)."""
    try:
        with open(map_json, "rb") as fh:
            data = json.load(fh)
    except (OSError, ValueError, RecursionError) as err:
        raise Rad2InputError(f"av2: unreadable map JSON: {_first_line(err)}", file=map_json, clip=clip_id) from None
    if not isinstance(data, dict):
        raise Rad2InputError("av2: map JSON is not an object", file=map_json, clip=clip_id)

    def pts(obj: object, where: str) -> tuple[np.ndarray, np.ndarray]:
        try:
            xs = np.asarray([float(p["x"]) for p in obj], float)
            ys = np.asarray([float(p["y"]) for p in obj], float)
        except (TypeError, KeyError, ValueError):
            raise Rad2InputError("av2: bad point list", file=map_json, clip=clip_id, field=where) from None
        if xs.size == 0:
            raise Rad2InputError("av2: empty point list", file=map_json, clip=clip_id, field=where)
        if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
            raise Rad2InputError("av2: non-finite map coordinates", file=map_json, clip=clip_id, field=where)
        return xs, ys

    out: list[MapElement] = []
    seen_boundaries: set[tuple] = set()
    for key, lane in _section(data, "lane_segments", map_json, clip_id).items():
        where = f"lane_segments.{key}"
        left = pts(lane.get("left_lane_boundary"), where + ".left_lane_boundary")
        right = pts(lane.get("right_lane_boundary"), where + ".right_lane_boundary")
        if lane.get("centerline"):
            cx, cy = pts(lane["centerline"], where + ".centerline")
        else:
            cx, cy = common.lane_centre_from_boundaries(left, right)
        out.append(MapElement(f"lane_{key}", "lane_center", cx, cy))
        for side, (bx, by) in (("left", left), ("right", right)):
            # Neighbouring lanes share a boundary; keep one copy (either direction).
            sig = tuple(np.round(np.stack([bx, by], 1), 2).ravel())
            rev = tuple(np.round(np.stack([bx[::-1], by[::-1]], 1), 2).ravel())
            if sig in seen_boundaries or rev in seen_boundaries:
                continue
            seen_boundaries.add(sig)
            out.append(MapElement(f"lane_{key}_{side}", "lane_boundary", bx, by))
    for key, area in _section(data, "drivable_areas", map_json, clip_id).items():
        ax, ay = pts(area.get("area_boundary"), f"drivable_areas.{key}.area_boundary")
        px, py = common.close_ring(ax, ay, repeat_first=False)
        out.append(MapElement(f"drivable_{key}", "drivable_area", px, py))
        ex, ey = common.close_ring(ax, ay, repeat_first=True)
        out.append(MapElement(f"edge_{key}", "road_edge", ex, ey))
    for key, cw in _section(data, "pedestrian_crossings", map_json, clip_id).items():
        e1 = pts(cw.get("edge1"), f"pedestrian_crossings.{key}.edge1")
        e2 = pts(cw.get("edge2"), f"pedestrian_crossings.{key}.edge2")
        # Both edges run the same way: outline = edge1 then edge2 reversed, closed.
        xs, ys = common.close_ring(np.concatenate([e1[0], e2[0][::-1]]), np.concatenate([e1[1], e2[1][::-1]]),
                                   repeat_first=True)
        out.append(MapElement(f"crosswalk_{key}", "crosswalk", xs, ys))
    return out


def _section(data: dict, name: str, file: Path, clip_id: str) -> dict:
    sec = data.get(name, {})
    if isinstance(sec, list):  # some exports store sections as lists with an "id" field
        sec = {str(item.get("id", i)): item for i, item in enumerate(sec) if isinstance(item, dict)}
    if not isinstance(sec, dict) or not all(isinstance(v, dict) for v in sec.values()):
        raise Rad2InputError(f"av2: map section {name} is malformed", file=file, clip=clip_id, field=name)
    return sec


def _first_line(err: BaseException) -> str:
    return (str(err).strip().splitlines() or [type(err).__name__])[0]
