"""The Parquet schema of clip datasets, conversion between tables and :class:`Clip`, and
validation of units and ranges.

Tables (one row per):
- ``clips``: clip — clip_id, source, scenario, dt (s), num_steps, ego_track_id
- ``tracks``: track × step — clip_id, track_id, step, x, y (m), yaw (rad), vx, vy (m/s),
  length, width (m), kind, valid. Rows are stored for each track from its first to its
  last valid step, in increasing step order (gaps inside kept with valid = false);
  steps outside are invalid.
- ``map``: map element — clip_id, element_id, kind, xs, ys (lists of m)
- ``signals`` (only where a clip has one): clip × traffic signal — see
  :mod:`rad2cli.data.signals`
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa

from rad2cli.data.clip import MAP_KINDS, TRACK_KINDS, Clip, MapElement
from rad2cli.data.signals import SIGNALS_SCHEMA, check_signals, rows_to_signals, signals_to_table
from rad2cli.errors import Rad2InputError

SCHEMA_VERSION = 1
MIN_DURATION_S = 5.0
MAX_ABS_COORD_M = 1.0e7
"""Bound on |x|, |y| of track coordinates, and the reach of every coordinate (tracks and
map) from the clip's origin (:func:`clip_origin`). City frames (the real samples' origins
lie 0.3–6.4 km from theirs, their maps within 1.7 km of the ego) and UTM northings
(< 1e7 m) fit. It keeps float arithmetic finite (1e304 overflowed sim/scene.py); it does
not keep the simulator cheap: a map point 5e6 m out still passes and makes the drivable
raster, which spans the map's bounding box, gigabytes."""
MAX_SPEED_MPS = 100.0
MAX_BOX_M = 30.0
"""Longest plausible box side (m): an articulated bus or road train is under 30 m."""
MAX_STEPS = 36_000
"""Longest clip a table may declare (an hour at 10 Hz): ``num_steps`` sizes dense arrays."""

CLIPS_SCHEMA = pa.schema([
    ("clip_id", pa.string()), ("source", pa.string()), ("scenario", pa.string()),
    ("dt", pa.float64()), ("num_steps", pa.int32()), ("ego_track_id", pa.string()),
])
TRACKS_SCHEMA = pa.schema([
    ("clip_id", pa.string()), ("track_id", pa.string()), ("step", pa.int32()),
    ("x", pa.float64()), ("y", pa.float64()), ("yaw", pa.float32()),
    ("vx", pa.float32()), ("vy", pa.float32()), ("length", pa.float32()), ("width", pa.float32()),
    ("kind", pa.string()), ("valid", pa.bool_()),
])
MAP_SCHEMA = pa.schema([
    ("clip_id", pa.string()), ("element_id", pa.string()), ("kind", pa.string()),
    ("xs", pa.list_(pa.float64())), ("ys", pa.list_(pa.float64())),
])
SCHEMAS = {"clips": CLIPS_SCHEMA, "tracks": TRACKS_SCHEMA, "map": MAP_SCHEMA, "signals": SIGNALS_SCHEMA}


_CLIPS_FIELDS = ("clip_id", "dt", "num_steps", "ego_track_id")
"""validate_clip's fields that live in the clips table (map fields: kind/xs of an element)."""


def clip_origin(clip: Clip) -> tuple[float, float]:
    """The clip's origin: the ego's first valid position (world frame, m). Every coordinate
    of a plausible clip lies within :data:`MAX_ABS_COORD_M` of it."""
    e = clip.ego_index
    k = int(np.argmax(clip.valid[e]))
    return float(clip.x[e, k]), float(clip.y[e, k])


def check_bounds(clip: Clip, file: object = None, *, files: dict | None = None) -> None:
    """Plausibility of the values of an otherwise well-formed clip: track coordinates,
    speeds and box sizes on valid steps, and map coordinates near the origin. ``files``:
    table name → file, as in :func:`validate_clip`."""
    cid = clip.clip_id
    files = files or {}

    def bad(msg, field, table="tracks"):
        raise Rad2InputError(msg, file=files.get(table, file), clip=cid, field=field)

    v = clip.valid
    for name in ("x", "y", "yaw", "vx", "vy", "length", "width"):
        if not np.all(np.isfinite(getattr(clip, name)[v])):
            bad("NaN or infinite values on valid steps", name)
    for name in ("x", "y"):
        if np.any(np.abs(getattr(clip, name)[v]) > MAX_ABS_COORD_M):
            bad(f"coordinates beyond {MAX_ABS_COORD_M:g} m", name)
    ox, oy = clip_origin(clip)
    for name, o in (("x", ox), ("y", oy)):
        if np.any(np.abs(getattr(clip, name)[v] - o) > MAX_ABS_COORD_M):
            bad(f"coordinates farther than {MAX_ABS_COORD_M:g} m from the clip's origin (the ego's first position)",
                name)
    speed = np.hypot(clip.vx[v], clip.vy[v])
    if np.any(speed > MAX_SPEED_MPS):
        bad(f"speed above {MAX_SPEED_MPS:g} m/s", "vx")
    for name in ("length", "width"):
        a = getattr(clip, name)[v]
        if np.any(a <= 0) or np.any(a > MAX_BOX_M):
            bad(f"box sizes must be in (0, {MAX_BOX_M:g}] m", name)
    for m in clip.map:
        for name, pts, o in (("xs", m.xs, ox), ("ys", m.ys, oy)):
            pts = np.asarray(pts, dtype=np.float64)
            if not np.all(np.isfinite(pts)):
                bad(f"element {m.element_id}: NaN or infinite coordinates", name, "map")
            if np.any(np.abs(pts - o) > MAX_ABS_COORD_M):
                bad(f"element {m.element_id}: coordinates farther than {MAX_ABS_COORD_M:g} m from the clip's origin",
                    name, "map")
    for sig in clip.signals:
        for name, v, o in (("stop_x", sig.stop_x, ox), ("stop_y", sig.stop_y, oy)):
            if not abs(v - o) <= MAX_ABS_COORD_M:
                bad(f"signal {sig.signal_id}: stop point farther than {MAX_ABS_COORD_M:g} m from the clip's origin",
                    name, "signals")


def validate_clip(clip: Clip, file: object = None, *, files: dict | None = None) -> None:
    """Check units, ranges and structure; raise :class:`Rad2InputError` naming the field.

    ``files``: table name ("clips", "tracks", "map", "signals") → the file it was read from, so an
    error names the table the bad value lives in; ``file`` stands in for any not given."""
    cid = clip.clip_id
    files = files or {}

    def bad(msg, field, table=None):
        table = table or ("clips" if field in _CLIPS_FIELDS else "tracks")
        raise Rad2InputError(msg, file=files.get(table, file), clip=cid, field=field)

    if not cid:
        bad("empty clip id", "clip_id")
    if not (np.isfinite(clip.dt) and 0.0 < clip.dt <= 1.0):
        bad(f"dt {clip.dt} s out of range (0, 1]", "dt")
    N, T = clip.x.shape if clip.x.ndim == 2 else (0, 0)
    if clip.x.ndim != 2 or T < 2:
        bad("tracks must be a (tracks, steps) array with at least 2 steps", "x")
    for name in ("y", "yaw", "vx", "vy", "length", "width", "valid"):
        if getattr(clip, name).shape != (N, T):
            bad(f"shape {getattr(clip, name).shape} != {(N, T)}", name)
    if clip.duration_s + 1e-9 < MIN_DURATION_S:
        bad(f"clip is {clip.duration_s:.1f} s long, shorter than {MIN_DURATION_S:.0f} s", "num_steps")
    ids = np.asarray(clip.track_ids)
    if len(set(ids.tolist())) != len(ids):
        bad("duplicate track ids", "track_id")
    if (ids == clip.ego_track_id).sum() != 1:
        bad(f"no ego track {clip.ego_track_id!r}", "ego_track_id")
    if not clip.valid[clip.ego_index].any():
        bad("ego track has no valid step", "valid")
    bad_kinds = set(np.asarray(clip.kinds).tolist()) - set(TRACK_KINDS)
    if bad_kinds:
        bad(f"unknown track kind(s) {sorted(bad_kinds)}; expected one of {TRACK_KINDS}", "kind")
    for m in clip.map:
        if m.kind not in MAP_KINDS:
            bad(f"unknown map kind {m.kind!r} (element {m.element_id})", "kind", "map")
        if len(m.xs) != len(m.ys) or len(m.xs) < 1:
            bad(f"element {m.element_id}: xs and ys must be non-empty and of equal length", "xs", "map")
        if not (np.all(np.isfinite(m.xs)) and np.all(np.isfinite(m.ys))):
            bad(f"element {m.element_id}: NaN or infinite coordinates", "xs", "map")
    check_signals(clip, files.get("signals", file))
    check_bounds(clip, file, files=files)


def clips_to_tables(clips: list[Clip]) -> dict[str, pa.Table]:
    """Dense in-memory clips -> the clip tables (rows of each clip contiguous), ``signals``
    included (empty when no clip has one; the writer then leaves it out)."""
    crow = {k: [] for k in CLIPS_SCHEMA.names}
    tparts, mrow = [], {k: [] for k in MAP_SCHEMA.names}
    for c in clips:
        for k, val in (("clip_id", c.clip_id), ("source", c.source), ("scenario", c.scenario),
                       ("dt", float(c.dt)), ("num_steps", c.num_steps), ("ego_track_id", c.ego_track_id)):
            crow[k].append(val)
        N, T = c.x.shape
        v = c.valid
        any_v = v.any(1)
        first = np.where(any_v, v.argmax(1), 0)
        last = np.where(any_v, T - 1 - v[:, ::-1].argmax(1), -1)
        steps = np.arange(T)
        keep = (steps[None] >= first[:, None]) & (steps[None] <= last[:, None])
        ti, si = np.nonzero(keep)
        tparts.append({
            "clip_id": np.full(len(ti), c.clip_id, dtype=object),
            "track_id": np.asarray(c.track_ids, dtype=object)[ti],
            "step": si.astype(np.int32),
            "x": c.x[ti, si], "y": c.y[ti, si], "yaw": c.yaw[ti, si].astype(np.float32),
            "vx": c.vx[ti, si].astype(np.float32), "vy": c.vy[ti, si].astype(np.float32),
            "length": c.length[ti, si].astype(np.float32), "width": c.width[ti, si].astype(np.float32),
            "kind": np.asarray(c.kinds, dtype=object)[ti], "valid": v[ti, si],
        })
        for m in c.map:
            mrow["clip_id"].append(c.clip_id)
            mrow["element_id"].append(m.element_id)
            mrow["kind"].append(m.kind)
            mrow["xs"].append(np.asarray(m.xs, dtype=np.float64))
            mrow["ys"].append(np.asarray(m.ys, dtype=np.float64))
    tracks = {k: np.concatenate([p[k] for p in tparts]) if tparts else [] for k in TRACKS_SCHEMA.names}
    return {
        "clips": pa.table(crow, schema=CLIPS_SCHEMA),
        "tracks": pa.table({k: pa.array(tracks[k], type=TRACKS_SCHEMA.field(k).type) for k in TRACKS_SCHEMA.names},
                           schema=TRACKS_SCHEMA),
        "map": pa.table(mrow, schema=MAP_SCHEMA),
        "signals": signals_to_table(clips),
    }


def check_table_schema(table: pa.Table, name: str, file: object) -> None:
    """Every column of the schema present with a compatible type."""
    want = SCHEMAS[name]
    for f in want:
        if f.name not in table.column_names:
            raise Rad2InputError(f"missing column {f.name!r} in the {name} table", file=file, field=f.name)
        got = table.schema.field(f.name).type
        if got != f.type and not (pa.types.is_integer(got) and pa.types.is_integer(f.type)) \
                and not (pa.types.is_floating(got) and pa.types.is_floating(f.type)) \
                and not (pa.types.is_dictionary(got) and got.value_type == f.type):
            raise Rad2InputError(f"column {f.name!r} has type {got}, expected {f.type}", file=file, field=f.name)


def tables_to_clips(clips_df: pd.DataFrame, tracks: pa.Table, map_tbl: pa.Table, file: object = None, *,
                    files: dict | None = None, signals: pa.Table | None = None) -> list[Clip]:
    """Rebuild dense clips from table rows (any subset of clips; the tracks need not be
    grouped, but each track's rows come in increasing step order). ``signals``: rows of the
    signals table (None: the dataset has none).

    ``files``: table name → file read, for errors (as in :func:`validate_clip`)."""
    files = files or {}
    cfile, tfile, mfile = (files.get(t, file) for t in ("clips", "tracks", "map"))
    tdf = tracks.to_pandas()
    mdf = map_tbl.to_pandas()
    t_groups = dict(tuple(tdf.groupby("clip_id", sort=False))) if len(tdf) else {}
    m_groups = dict(tuple(mdf.groupby("clip_id", sort=False))) if len(mdf) else {}
    sdf = signals.to_pandas() if signals is not None else None
    s_groups = dict(tuple(sdf.groupby("clip_id", sort=False))) if sdf is not None and len(sdf) else {}
    if sdf is not None and sdf["clip_id"].isna().any():
        raise Rad2InputError("null value in the signals table", file=files.get("signals", file), field="clip_id")
    orphan = set(s_groups) - set(clips_df["clip_id"])
    if orphan:
        raise Rad2InputError("signals rows name a clip the clips table does not hold", file=files.get("signals", file),
                             clip=sorted(orphan)[0], field="clip_id")
    out = []
    for col in ("clip_id", "source", "scenario", "dt", "num_steps", "ego_track_id"):
        if clips_df[col].isna().any():
            raise Rad2InputError("null value in the clips table", file=cfile, field=col)
    for col in ("clip_id", "track_id", "step", "kind", "valid"):
        if tdf[col].isna().any():
            raise Rad2InputError("null value in the tracks table", file=tfile, field=col)
    for col in ("clip_id", "element_id", "kind", "xs", "ys"):
        if mdf[col].isna().any():
            raise Rad2InputError("null value in the map table", file=mfile, field=col)
    for row in clips_df.itertuples(index=False):
        cid = row.clip_id
        T = int(row.num_steps)
        if not 2 <= T <= MAX_STEPS:
            raise Rad2InputError(f"num_steps {T} outside 2..{MAX_STEPS}", file=cfile, clip=cid, field="num_steps")
        g = t_groups.get(cid)
        if g is None or not len(g):
            raise Rad2InputError("clip has no track rows", file=tfile, clip=cid, field="tracks")
        tid_codes, tids = pd.factorize(g["track_id"], sort=False)
        steps = g["step"].to_numpy()
        if steps.min() < 0 or steps.max() >= T:
            raise Rad2InputError(f"step outside 0..{T - 1}", file=tfile, clip=cid, field="step")
        N = len(tids)
        if np.unique(tid_codes.astype(np.int64) * T + steps).size != len(steps):
            raise Rad2InputError("duplicate (track_id, step) rows", file=tfile, clip=cid, field="step")
        order = np.argsort(tid_codes, kind="stable")  # each track's rows in file order
        same = tid_codes[order][1:] == tid_codes[order][:-1]
        if np.any(np.diff(steps[order])[same] <= 0):
            raise Rad2InputError("steps of a track are not increasing", file=tfile, clip=cid, field="step")
        arrs = {}
        for k in ("x", "y", "yaw", "vx", "vy", "length", "width"):
            a = np.zeros((N, T), dtype=np.float64)
            a[tid_codes, steps] = g[k].to_numpy(dtype=np.float64)
            arrs[k] = a
        valid = np.zeros((N, T), dtype=bool)
        valid[tid_codes, steps] = g["valid"].to_numpy(dtype=bool)
        kinds = np.empty(N, dtype=object)
        kinds[tid_codes] = g["kind"].to_numpy(dtype=object)
        mg = m_groups.get(cid)
        elems = ()
        if mg is not None:
            elems = tuple(
                MapElement(str(e), str(k), np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64))
                for e, k, xs, ys in zip(mg["element_id"], mg["kind"], mg["xs"], mg["ys"])
            )
        clip = Clip(
            clip_id=str(cid), source=str(row.source), scenario=str(row.scenario), dt=float(row.dt),
            ego_track_id=str(row.ego_track_id), track_ids=np.asarray(tids, dtype=object), kinds=kinds,
            valid=valid, map=elems, **arrs,
            signals=rows_to_signals(s_groups.get(cid), str(cid), files.get("signals", file)),
        )
        validate_clip(clip, file=file, files=files)
        out.append(clip)
    return out
