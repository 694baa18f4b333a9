"""ScenarioNet scenario pickles (nuScenes, Waymo, nuPlan, ... converted) → Clips.

Each ``*.pkl`` is one scenario dict: ``id``, ``length``, ``metadata`` (``sdc_id`` = ego
track key, ``sample_rate`` = s per step, optional ``ts``), ``tracks[id]`` (``type``,
``state`` with position (T, 3), heading (T,), velocity (T, 2), length/width (T,) or
(T, 1), valid (T,)) and ``map_features[id]`` (``type``, ``polyline`` and/or
``polygon``). Pickles are loaded only through :mod:`rad2cli.safe_pickle`.

Traffic lights (``dynamic_map_states[id]``, :func:`read_signals`) follow the layout of
ScenarioNet's converters (metadriverse/scenarionet, ``converter/waymo/utils.py``
``extract_dynamic_map_states`` and ``converter/nuplan/utils.py``
``extract_traffic_light``): ``type`` "TRAFFIC_LIGHT", ``state.object_state`` a list of
one state per step (WOMD's ``LANE_STATE_*`` names from the Waymo converter, MetaDrive's
``TRAFFIC_LIGHT_RED/YELLOW/GREEN/UNKNOWN`` from nuPlan's, None where unobserved),
``lane`` the controlled lane's map-feature id, ``stop_point`` [x, y(, z)] (None until
the nuPlan converter saw the light) and ``metadata``. The nuScenes converter writes an
empty dict: nuScenes records no signal states.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from rad2cli.data.clip import Clip, MapElement
from rad2cli.data.signals import state_index
from rad2cli.data.sources import common
from rad2cli.errors import Rad2InputError
from rad2cli.safe_pickle import safe_load

SOURCE = "scenarionet"
INDEX_FILES = ("dataset_summary.pkl", "dataset_mapping.pkl")  # ScenarioNet dataset indices


def read(path: Path) -> Iterator[Clip]:
    """Clips of every ScenarioNet scenario pickle at ``path`` (file or folder, recursive),
    skipping the dataset_summary / dataset_mapping index files."""
    for file in common.find_files(Path(path), ["*.pkl"], SOURCE, exclude=INDEX_FILES):
        yield read_scenario(file)


def read_scenario(file: Path) -> Clip:
    """One Clip from a ScenarioNet scenario pickle."""
    sc = safe_load(file)
    if not isinstance(sc, Mapping):
        raise Rad2InputError("scenarionet: pickle does not hold a scenario dict", file=file)
    clip_id = str(sc.get("id", Path(file).stem))
    meta = _get(sc, "metadata", Mapping, file, clip_id)
    tracks = _get(sc, "tracks", Mapping, file, clip_id)
    features = sc.get("map_features", {}) or {}
    if "sdc_id" not in meta:
        raise Rad2InputError("scenarionet: no ego (metadata.sdc_id)", file=file, clip=clip_id, field="metadata.sdc_id")
    ego = str(meta["sdc_id"])
    if ego not in {str(k) for k in tracks}:
        raise Rad2InputError(f"scenarionet: ego track {ego!r} not in tracks", file=file, clip=clip_id,
                             field="metadata.sdc_id")

    ids, kinds, rows = [], [], []
    num_steps = None
    for tid, track in tracks.items():
        where = f"tracks.{tid}"
        if not isinstance(track, Mapping) or not isinstance(track.get("state"), Mapping):
            raise Rad2InputError("scenarionet: track without a state dict", file=file, clip=clip_id, field=where)
        st = track["state"]
        pos = _array(st, "position", file, clip_id, where)
        if pos.ndim != 2 or pos.shape[1] < 2:
            raise Rad2InputError("scenarionet: position must be (T, 2 or 3)", file=file, clip=clip_id,
                                 field=where + ".state.position")
        t = pos.shape[0]
        num_steps = t if num_steps is None else num_steps
        if t != num_steps:
            raise Rad2InputError(f"scenarionet: track has {t} steps, others {num_steps}", file=file, clip=clip_id,
                                 field=where + ".state.position")
        kind, (dl, dw) = common.kind_and_size(common.SCENARIONET_TYPES, str(track.get("type", "UNSET")))
        vel = _array(st, "velocity", file, clip_id, where, default=np.zeros((t, 2)))
        row = {
            "x": pos[:, 0], "y": pos[:, 1],
            "yaw": _array(st, "heading", file, clip_id, where, default=np.zeros(t)).reshape(-1),
            "vx": vel.reshape(t, -1)[:, 0], "vy": vel.reshape(t, -1)[:, 1],
            "length": _array(st, "length", file, clip_id, where, default=np.full(t, dl)).reshape(-1),
            "width": _array(st, "width", file, clip_id, where, default=np.full(t, dw)).reshape(-1),
            "valid": _array(st, "valid", file, clip_id, where).reshape(-1) > 0.5,
        }
        for name, arr in row.items():
            if arr.shape != (t,):
                raise Rad2InputError(f"scenarionet: {name} has shape {arr.shape}, expected ({t},)", file=file,
                                     clip=clip_id, field=f"{where}.state.{name}")
        ids.append(str(tid))
        kinds.append(kind)
        rows.append(row)
    if not rows:
        raise Rad2InputError("scenarionet: scenario has no tracks", file=file, clip=clip_id, field="tracks")

    dt = float(meta.get("sample_rate", common.DT) or common.DT)
    ts = meta.get("ts")
    times = np.asarray(ts, float).reshape(-1) if ts is not None else np.arange(num_steps) * dt
    if times.size != num_steps:
        times = np.arange(num_steps) * dt
    stack = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
    valid = stack.pop("valid")
    _fix_sizes(stack, [str(tracks[k].get("type")) for k in tracks], kinds)
    elems = read_map(features, file, clip_id)
    return common.build_clip(
        file=file, clip_id=clip_id, source=SOURCE, ego_track_id=ego, track_ids=ids, kinds=kinds, times=times,
        fields=stack, valid=valid, map_elements=elems,
        signals=read_signals(sc.get("dynamic_map_states") or {}, num_steps, elems, file, clip_id),
        field_names={"x": "state.position", "y": "state.position", "yaw": "state.heading",
                     "vx": "state.velocity", "vy": "state.velocity", "length": "state.length",
                     "width": "state.width", "time": "metadata.ts", "valid": "state.valid"},
    )


def _fix_sizes(stack: dict[str, np.ndarray], types: list[str], kinds: list[str]) -> None:
    """Fill unobserved sizes of ``stack``'s (N, T) length and width with the kind defaults of
    each track's source ``types``, and undo a converter's swap of length and width, in place."""
    # Sizes can be NaN on steps the converter left unobserved; fall back to kind defaults.
    defaults, bad = {}, {}
    for name, col in (("length", 0), ("width", 1)):
        defaults[name] = np.asarray([common.kind_and_size(common.SCENARIONET_TYPES, t)[1][col]
                                     for t in types])[:, None]
        bad[name] = ~np.isfinite(stack[name]) | (stack[name] <= 0)
        stack[name] = np.where(bad[name], defaults[name], stack[name])
    # ScenarioNet's nuScenes converter stores the ego's length and width swapped
    # (1.73 m long, 4.08 m wide); a vehicle is never wider than long, so swap such tracks.
    is_vehicle = np.asarray([k == "vehicle" for k in kinds])
    swapped = is_vehicle & (np.nanmedian(stack["length"], 1) < np.nanmedian(stack["width"], 1))
    if swapped.any():
        stack["length"][swapped], stack["width"][swapped] = stack["width"][swapped], stack["length"][swapped].copy()
        # A default filled in above was not swapped by the converter: the size it stands for keeps its default.
        for name, other in (("length", "width"), ("width", "length")):
            stack[name] = np.where(swapped[:, None] & bad[other], defaults[name], stack[name])


def read_map(features: Mapping, file: Path, clip_id: str) -> list[MapElement]:
    """Map elements: LANE_* → lane_center (polyline) + drivable_area (polygon, if any);
    ROAD_LINE_* → lane_boundary, except the nuScenes converter's ``boundary_*`` road
    outlines and ROAD_EDGE_* → road_edge; CROSSWALK → crosswalk (closed outline).

    Where the scenario has closed ``boundary_*`` outlines (the nuScenes converter's
    drivable-area polygons, exteriors and holes), they are the drivable_area and the lane
    polygons are not: lane polygons miss the intersections and lane connectors (the
    logged ego lay off them on 16-39 % of its steps in the nuScenes samples), and with
    both, the even-odd fill of the off-road raster would cancel where they overlap."""
    if not isinstance(features, Mapping):
        raise Rad2InputError("scenarionet: map_features is not a dict", file=file, clip=clip_id, field="map_features")
    out: list[MapElement] = []
    lane_polys: list[MapElement] = []
    outlines: list[MapElement] = []
    for fid, feat in features.items():
        if not isinstance(feat, Mapping):
            continue
        ftype = str(feat.get("type", ""))
        where = f"map_features.{fid}"
        line = _points(feat.get("polyline"), file, clip_id, where + ".polyline")
        poly = _points(feat.get("polygon"), file, clip_id, where + ".polygon")
        if ftype.startswith("LANE"):
            if line is not None:
                out.append(MapElement(f"lane_{fid}", "lane_center", *line))
            if poly is not None and poly[0].size >= 3:
                ring = common.close_ring(*poly, repeat_first=False)
                lane_polys.append(MapElement(f"drivable_{fid}", "drivable_area", *ring))
        elif ftype.startswith("ROAD_EDGE") or (ftype.startswith("ROAD_LINE") and str(fid).startswith("boundary_")):
            if line is not None:
                out.append(MapElement(f"edge_{fid}", "road_edge", *line))
                if str(fid).startswith("boundary_") and _closed(*line):
                    outlines.append(MapElement(f"drivable_{fid}", "drivable_area",
                                               *common.close_ring(*line, repeat_first=False)))
        elif ftype.startswith("ROAD_LINE"):
            if line is not None:
                out.append(MapElement(f"line_{fid}", "lane_boundary", *line))
        elif ftype == "CROSSWALK":
            ring = poly if poly is not None else line
            if ring is not None:
                out.append(MapElement(f"crosswalk_{fid}", "crosswalk", *common.close_ring(*ring, repeat_first=True)))
    return out + (outlines or lane_polys)


def read_signals(states: Mapping, num_steps: int, elements: list[MapElement], file: Path, clip_id: str) -> list[tuple]:
    """(signal id, lane element id, stop x, stop y, states (T,)) per ``TRAFFIC_LIGHT`` entry of
    ``dynamic_map_states`` (see the module docstring). A light without a stop point is
    left out (nothing places it); a state list of the wrong length, an unknown state
    name or a non-numeric stop point is refused."""
    if not isinstance(states, Mapping):
        raise Rad2InputError("scenarionet: dynamic_map_states is not a dict", file=file, clip=clip_id,
                             field="dynamic_map_states")
    out, element_ids = [], {m.element_id for m in elements}
    for sid, light in states.items():
        where = f"dynamic_map_states.{sid}"
        if not isinstance(light, Mapping) or str(light.get("type", "TRAFFIC_LIGHT")) != "TRAFFIC_LIGHT":
            continue
        seq = (light.get("state") or {}).get("object_state") if isinstance(light.get("state"), Mapping) else None
        if seq is None or isinstance(seq, (str, bytes)) or len(seq) != num_steps:
            raise Rad2InputError(f"scenarionet: state.object_state must list {num_steps} states", file=file,
                                 clip=clip_id, field=where + ".state.object_state")
        codes = np.array([state_index(v, file=file, clip=clip_id, field=where + ".state.object_state")
                          for v in seq], np.int8)
        if light.get("stop_point") is None:
            continue
        pt = _points([light["stop_point"]], file, clip_id, where + ".stop_point")
        if pt is None:
            continue
        lane = f"lane_{light.get('lane')}"
        out.append((str(sid), lane if lane in element_ids else "", float(pt[0][0]), float(pt[1][0]), codes))
    return out


def _closed(xs: np.ndarray, ys: np.ndarray, tol_m: float = 0.5) -> bool:
    """Whether a polyline of at least 3 points ends within ``tol_m`` of its start."""
    return xs.size >= 3 and float(np.hypot(xs[-1] - xs[0], ys[-1] - ys[0])) <= tol_m


def _points(obj: object, file: Path, clip_id: str, where: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(xs, ys) of an (P, 2|3) point list/array, None when absent or empty."""
    if obj is None:
        return None
    try:
        arr = np.asarray(obj, dtype=float)
    except (TypeError, ValueError):
        raise Rad2InputError("scenarionet: bad point list", file=file, clip=clip_id, field=where) from None
    if arr.size == 0:
        return None
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise Rad2InputError(f"scenarionet: points have shape {arr.shape}", file=file, clip=clip_id, field=where)
    if not np.all(np.isfinite(arr[:, :2])):
        raise Rad2InputError("scenarionet: non-finite map coordinates", file=file, clip=clip_id, field=where)
    return arr[:, 0].copy(), arr[:, 1].copy()


def _get(d: Mapping, key: str, typ: type, file: Path, clip_id: str):
    if not isinstance(d.get(key), typ):
        raise Rad2InputError(f"scenarionet: missing or malformed {key}", file=file, clip=clip_id, field=key)
    return d[key]


def _array(st: Mapping, key: str, file: Path, clip_id: str, where: str, default: np.ndarray | None = None):
    if key not in st or st[key] is None:
        if default is None:
            raise Rad2InputError(f"scenarionet: missing state.{key}", file=file, clip=clip_id,
                                 field=f"{where}.state.{key}")
        return default
    try:
        return np.asarray(st[key], dtype=float)
    except (TypeError, ValueError):
        raise Rad2InputError(f"scenarionet: state.{key} is not numeric", file=file, clip=clip_id,
                             field=f"{where}.state.{key}") from None
