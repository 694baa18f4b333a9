"""Helpers shared by the real-log adapters (av2, womd, scenarionet).

File discovery, object-type → kind mapping with default sizes, resampling tracks to a
fixed rate, polyline resampling, the ego-path route and the final assembly of a
:class:`~rad2cli.data.clip.Clip` with the input checks every adapter needs.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from rad2cli.data.clip import TRACK_KINDS, Clip, MapElement, TrafficSignal
from rad2cli.data.schema import check_bounds
from rad2cli.data.signals import check_signals, hold_states
from rad2cli.errors import Rad2InputError

DT = 0.1  # s, the workbench's fixed rate (10 Hz)
MIN_DURATION_S = 5.0  # shorter clips cannot hold a planning horizon plus history
TRACK_FIELDS = ("x", "y", "yaw", "vx", "vy", "length", "width")

# Default footprint (length, width) in metres when the source has none (av2).
DEFAULT_SIZE = {
    "vehicle": (4.5, 2.0),
    "pedestrian": (0.7, 0.7),
    "cyclist": (2.0, 0.8),
    "static": (1.0, 1.0),
}

# Source object type → (kind, size override or None for the kind default).
AV2_TYPES: Mapping[str, tuple[str, tuple[float, float] | None]] = {
    "vehicle": ("vehicle", None),
    "bus": ("vehicle", (12.0, 2.6)),
    "pedestrian": ("pedestrian", None),
    "cyclist": ("cyclist", None),
    "motorcyclist": ("cyclist", (2.2, 0.9)),
    "riderless_bicycle": ("static", (1.8, 0.6)),
    "static": ("static", None),
    "background": ("static", None),
    "construction": ("static", None),
    "unknown": ("static", None),
}
WOMD_TYPES: Mapping[int, tuple[str, tuple[float, float] | None]] = {
    0: ("static", None),  # TYPE_UNSET
    1: ("vehicle", None),
    2: ("pedestrian", None),
    3: ("cyclist", None),
    4: ("static", None),  # TYPE_OTHER
}
SCENARIONET_TYPES: Mapping[str, tuple[str, tuple[float, float] | None]] = {
    "VEHICLE": ("vehicle", None),
    "PEDESTRIAN": ("pedestrian", None),
    "CYCLIST": ("cyclist", None),
    "TRAFFIC_CONE": ("static", (0.4, 0.4)),
    "TRAFFIC_BARRIER": ("static", (2.0, 0.5)),
    "TRAFFIC_OBJECT": ("static", None),
    "GROUND_PLANE": ("static", None),
    "OTHER": ("static", None),
    "UNSET": ("static", None),
}


def first_line(err: BaseException) -> str:
    """The first line of an error's message (its type name when empty), for one-line reports."""
    return (str(err).strip().splitlines() or [type(err).__name__])[0]


def kind_and_size(table: Mapping, source_type: object) -> tuple[str, tuple[float, float]]:
    """Kind and default (length, width) of a source object type; unknown types → static."""
    kind, size = table.get(source_type, ("static", None))
    assert kind in TRACK_KINDS
    return kind, size if size is not None else DEFAULT_SIZE[kind]


def find_files(path: Path, patterns: Iterable[str], source: str, *, exclude: Iterable[str] = ()) -> list[Path]:
    """The source's files at ``path`` (a file, or a folder searched recursively), sorted.

    Raises Rad2InputError when the path is missing or holds no matching file.
    """
    path = Path(path)
    if not path.exists():
        raise Rad2InputError(f"{source}: path does not exist", file=path)
    skip = set(exclude)
    if path.is_file():
        if path.name in skip:
            raise Rad2InputError(f"{source}: {path.name} is an index file, not a scenario", file=path)
        return [path]
    found = {p for pat in patterns for p in path.rglob(pat) if p.is_file() and p.name not in skip}
    if not found:
        raise Rad2InputError(f"{source}: no {' or '.join(patterns)} files found", file=path)
    return sorted(found)


def require_finite(values: np.ndarray, valid: np.ndarray, *, file: object, clip: object, field: str) -> None:
    """Refuse NaN/inf on valid steps. values: (N, T) or (T,), valid broadcastable to it."""
    bad = ~np.isfinite(values) & np.broadcast_to(valid, values.shape)
    if bad.any():
        where = np.argwhere(bad)[0]
        raise Rad2InputError(
            f"non-finite value on a valid step at index {tuple(int(i) for i in where)}",
            file=file, clip=clip, field=field,
        )


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def resample_tracks(
    times: np.ndarray, fields: Mapping[str, np.ndarray], valid: np.ndarray, dt: float = DT
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Resample (N, T_src) track arrays sampled at ``times`` (T_src,) s onto a grid of step dt.

    Linear interpolation; ``yaw`` is interpolated along the shorter arc (a local unwrap,
    so invalid zeros between observations never enter it). A new step is valid only
    when both source neighbours are valid (or it falls on a valid source step). Returns
    arrays of shape (N, T) with T = floor((t_end - t_0) / dt) + 1. When the source is
    already on that grid the inputs come back unchanged.
    """
    times = np.asarray(times, dtype=float)
    if times.size < 2 or np.any(np.diff(times) <= 0):
        raise ValueError("times must be strictly increasing with at least 2 samples")
    rel = times - times[0]
    n_out = int(np.floor(rel[-1] / dt + 1e-6)) + 1
    grid = np.arange(n_out) * dt
    if rel.size == n_out and np.allclose(rel, grid, atol=1e-3 * dt):
        return dict(fields), valid.astype(bool)
    # Upper neighbour index and weight per grid time; exact hits get weight 0 on the upper.
    hi = np.clip(np.searchsorted(rel, grid, side="left"), 1, rel.size - 1)
    lo = hi - 1
    w = (grid - rel[lo]) / (rel[hi] - rel[lo])
    exact_lo = np.isclose(w, 0.0, atol=1e-6)
    exact_hi = np.isclose(w, 1.0, atol=1e-6)
    v = valid.astype(bool)
    out_valid = (v[:, lo] & v[:, hi]) | (exact_lo & v[:, lo]) | (exact_hi & v[:, hi])
    out: dict[str, np.ndarray] = {}
    for name, arr in fields.items():
        a, b = arr[:, lo], arr[:, hi]
        # At exact hits take the hit sample so an invalid neighbour never leaks in.
        a = np.where(exact_hi, b, a)
        b = np.where(exact_lo, a, b)
        if name == "yaw":
            res = wrap_angle(a + w * wrap_angle(b - a))
        else:
            res = a + w * (b - a)
        out[name] = np.where(out_valid, res, 0.0)
    return out, out_valid


def arc_length(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Cumulative arc length (P,) of a polyline, starting at 0."""
    seg = np.hypot(np.diff(xs), np.diff(ys))
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_polyline(xs: np.ndarray, ys: np.ndarray, num: int) -> tuple[np.ndarray, np.ndarray]:
    """``num`` points evenly spaced by arc length along the polyline (P,) → (num,)."""
    s = arc_length(xs, ys)
    if s[-1] <= 0.0:
        return np.full(num, float(xs[0])), np.full(num, float(ys[0]))
    keep = np.concatenate([[True], np.diff(s) > 0])  # repeated points break interp
    t = np.linspace(0.0, s[-1], num)
    return np.interp(t, s[keep], xs[keep]), np.interp(t, s[keep], ys[keep])


def lane_centre_from_boundaries(
    left: tuple[np.ndarray, np.ndarray], right: tuple[np.ndarray, np.ndarray], spacing: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Centreline as the mean of both boundaries resampled to the same point count by arc
    length (about ``spacing`` m apart along the longer one). Inputs (P_l,), (P_r,)."""
    length = max(arc_length(*left)[-1], arc_length(*right)[-1])
    num = max(2, int(np.ceil(length / spacing)) + 1)
    lx, ly = resample_polyline(*left, num)
    rx, ry = resample_polyline(*right, num)
    return 0.5 * (lx + rx), 0.5 * (ly + ry)


def close_ring(xs: np.ndarray, ys: np.ndarray, *, repeat_first: bool) -> tuple[np.ndarray, np.ndarray]:
    """A ring with the first point repeated at the end (outline polylines) or not (polygons)."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    same = xs.size > 1 and xs[0] == xs[-1] and ys[0] == ys[-1]
    if same and not repeat_first:
        return xs[:-1], ys[:-1]
    if repeat_first and not same:
        return np.append(xs, xs[0]), np.append(ys, ys[0])
    return xs, ys


def route_from_ego(
    x: np.ndarray, y: np.ndarray, yaw: np.ndarray, valid: np.ndarray, *, spacing: float = 1.0, extend_m: float = 30.0
) -> MapElement:
    """The ego's own logged path as its route: valid steps (T,) resampled every ~spacing m,
    then extended ``extend_m`` straight ahead along the final logged heading so a planner
    has a reference beyond the end of the log. A stopped ego gets just the extension."""
    idx = np.flatnonzero(valid)
    px, py = x[idx], y[idx]
    total = arc_length(px, py)[-1] if idx.size > 1 else 0.0
    if total >= spacing:
        px, py = resample_polyline(px, py, int(np.ceil(total / spacing)) + 1)
    else:
        px, py = px[:1], py[:1]
    heading = float(yaw[idx[-1]])
    ext = np.arange(1, int(np.ceil(extend_m / spacing)) + 1) * (extend_m / np.ceil(extend_m / spacing))
    rx = np.concatenate([px, px[-1] + ext * np.cos(heading)])
    ry = np.concatenate([py, py[-1] + ext * np.sin(heading)])
    return MapElement("route", "route", rx, ry)


def build_clip(
    *,
    file: object,
    clip_id: str,
    source: str,
    ego_track_id: str,
    track_ids: list[str],
    kinds: list[str],
    times: np.ndarray,
    fields: Mapping[str, np.ndarray],
    valid: np.ndarray,
    map_elements: Iterable[MapElement],
    field_names: Mapping[str, str] | None = None,
    dt: float = DT,
    signals: Iterable[tuple[str, str, float, float, np.ndarray]] = (),
) -> Clip:
    """Check, resample to ``dt`` and assemble a Clip (adds the route).

    fields: the (N, T_src) arrays named in TRACK_FIELDS; valid (N, T_src); times (T_src,) s.
    signals: (signal id, lane element id, stop x, stop y, states (T_src,) int) per traffic
    signal; the states are held onto the grid (:func:`rad2cli.data.signals.hold_states`).
    field_names maps our field names to the source's for error messages.
    Refuses non-finite values on valid steps, clips shorter than MIN_DURATION_S, a
    missing ego or an ego without valid steps, and non-finite map coordinates.
    """
    names = dict(field_names or {})
    valid = np.asarray(valid, dtype=bool)
    for name in TRACK_FIELDS:
        require_finite(np.asarray(fields[name], float), valid, file=file, clip=clip_id, field=names.get(name, name))
    times = np.asarray(times, float)
    require_finite(times, np.ones_like(times, bool), file=file, clip=clip_id, field=names.get("time", "time"))
    if times.size < 2 or np.any(np.diff(times) <= 0):
        raise Rad2InputError("timestamps are not strictly increasing", file=file, clip=clip_id,
                             field=names.get("time", "time"))
    duration = float(times[-1] - times[0])
    if duration < MIN_DURATION_S - 1e-6:
        raise Rad2InputError(
            f"clip lasts {duration:.1f} s, shorter than {MIN_DURATION_S:.0f} s",
            file=file, clip=clip_id, field=names.get("time", "time"),
        )
    ids = np.asarray([str(t) for t in track_ids])
    hits = np.flatnonzero(ids == str(ego_track_id))
    if hits.size != 1:
        raise Rad2InputError(
            f"ego track {ego_track_id!r} {'not found' if hits.size == 0 else 'found more than once'}",
            file=file, clip=clip_id, field=names.get("track_id", "track_id"),
        )
    # Zero invalid steps before resampling so garbage there cannot leak into interpolation.
    clean = {k: np.where(valid, np.asarray(fields[k], float), 0.0) for k in TRACK_FIELDS}
    clean["yaw"] = np.where(valid, wrap_angle(clean["yaw"]), 0.0)  # sources may exceed ±pi
    out, out_valid = resample_tracks(times, clean, valid, dt)
    ego = int(hits[0])
    if not out_valid[ego].any():
        raise Rad2InputError("ego track has no valid steps", file=file, clip=clip_id, field=names.get("valid", "valid"))
    elements = list(map_elements)
    for m in elements:
        if not (np.all(np.isfinite(m.xs)) and np.all(np.isfinite(m.ys))):
            raise Rad2InputError("non-finite map coordinates", file=file, clip=clip_id, field=f"map {m.element_id}")
    route = route_from_ego(out["x"][ego], out["y"][ego], out["yaw"][ego], out_valid[ego])
    clip = Clip(
        clip_id=str(clip_id),
        source=source,
        scenario="unknown",
        dt=float(dt),
        ego_track_id=str(ego_track_id),
        track_ids=ids,
        kinds=np.asarray(kinds, dtype=str),
        x=out["x"], y=out["y"], yaw=out["yaw"], vx=out["vx"], vy=out["vy"],
        length=out["length"], width=out["width"],
        valid=out_valid,
        map=tuple(elements) + (route,),
        signals=tuple(TrafficSignal(str(sid), str(lane), float(x), float(y), hold_states(times, st, dt)[0])
                      for sid, lane, x, y, st in signals),
    )
    check_signals(clip, file)
    check_bounds(clip, file)  # here, not only in write_dataset, so the refusal names the source file
    return clip
