"""The ``signals`` table of a dataset: traffic-signal states per clip, and their checks.

One row per (clip, signal), the states of all steps in one list:

| column | type | meaning |
|---|---|---|
| clip_id | string | the clip |
| signal_id | string | the signal, unique within the clip (WOMD: its lane id) |
| lane_id | string | ``element_id`` of the controlled ``lane_center`` ("" when the map lacks it) |
| stop_x, stop_y | float64 | stop point (m, dataset frame, like the tracks) |
| state | list<int8> | per step (length ``num_steps``), index into :data:`SIGNAL_STATES` |

Per (clip, signal) rather than per (clip, signal, step): a signal's position and lane
do not change over a clip, so a row per step would repeat them 91–200 times, and the
readers (the simulator, the raster, the viewer) want the whole series at once. The
list is int8, so a clip's signals stay a few hundred bytes each.

The table is written only where some clip has a signal (:func:`any_signals`): datasets
from sources without signals (synthetic, AV2) have no ``signals.parquet``, no manifest
entry for it, and keep the version hashes they had before the table existed.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
import pyarrow as pa

from rad2cli.data.clip import SIGNAL_STATES, Clip, TrafficSignal
from rad2cli.errors import Rad2InputError

TABLE = "signals"
SIGNALS_SCHEMA = pa.schema([
    ("clip_id", pa.string()), ("signal_id", pa.string()), ("lane_id", pa.string()),
    ("stop_x", pa.float64()), ("stop_y", pa.float64()), ("state", pa.list_(pa.int8())),
])
NUM_STATES = len(SIGNAL_STATES)

# Source state names → state index. WOMD's enum names as ScenarioNet's Waymo converter keeps
# them (``TrafficSignalLaneState.State.Name``), and MetaDrive's four ``TRAFFIC_LIGHT_*``
# strings that its nuScenes/nuPlan converters write (MetaDriveType.LIGHT_GREEN etc.).
STATE_NAMES: Mapping[str, int] = {
    **{f"LANE_STATE_{s.upper()}": i for i, s in enumerate(SIGNAL_STATES)},
    "TRAFFIC_LIGHT_UNKNOWN": 0, "TRAFFIC_LIGHT_RED": 1, "TRAFFIC_LIGHT_YELLOW": 2, "TRAFFIC_LIGHT_GREEN": 3,
}


def any_signals(clips) -> bool:
    """Whether any of ``clips`` carries a signal."""
    return any(c.signals for c in clips)


def signals_to_table(clips: list[Clip]) -> pa.Table:
    """The signals of ``clips`` as one table (rows of each clip contiguous, in clip order)."""
    rows = {k: [] for k in SIGNALS_SCHEMA.names}
    for c in clips:
        for s in c.signals:
            for k, v in (("clip_id", c.clip_id), ("signal_id", s.signal_id), ("lane_id", s.lane_id),
                         ("stop_x", float(s.stop_x)), ("stop_y", float(s.stop_y)),
                         ("state", np.asarray(s.state, np.int8))):
                rows[k].append(v)
    return pa.table(rows, schema=SIGNALS_SCHEMA)


def check_signals(clip: Clip, file: object = None) -> None:
    """Structure and ranges of a clip's signals: unique ids, finite stop points, one state
    per step, every state a known index. ``file``: the signals table, for the message."""

    def bad(msg: str, field: str):
        raise Rad2InputError(msg, file=file, clip=clip.clip_id, field=field)

    seen = set()
    for s in clip.signals:
        if not isinstance(s.signal_id, str) or not s.signal_id:
            bad("empty signal id", "signal_id")
        if s.signal_id in seen:
            bad(f"duplicate signal id {s.signal_id!r}", "signal_id")
        seen.add(s.signal_id)
        if not isinstance(s.lane_id, str):
            bad(f"signal {s.signal_id}: lane id is not a string", "lane_id")
        for name in ("stop_x", "stop_y"):
            if not np.isfinite(getattr(s, name)):
                bad(f"signal {s.signal_id}: NaN or infinite stop point", name)
        st = np.asarray(s.state)
        if st.shape != (clip.num_steps,):
            bad(f"signal {s.signal_id}: {st.shape[0] if st.ndim == 1 else st.shape} states for "
                f"{clip.num_steps} steps", "state")
        if st.size and (st.min() < 0 or st.max() >= NUM_STATES):
            bad(f"signal {s.signal_id}: state {int(st.min() if st.min() < 0 else st.max())} outside "
                f"0..{NUM_STATES - 1} ({', '.join(SIGNAL_STATES)})", "state")


def rows_to_signals(rows: pd.DataFrame | None, clip_id: str, file: object = None
                    ) -> tuple[TrafficSignal, ...]:
    """One clip's rows of the signals table → its signals (None or no rows: none).
    Nulls are refused here; the rest (one state per step, known states) is
    :func:`check_signals`' job once the clip is built."""
    if rows is None or not len(rows):
        return ()
    for col in SIGNALS_SCHEMA.names:
        if rows[col].isna().any():
            raise Rad2InputError("null value in the signals table", file=file, clip=clip_id, field=col)
    return tuple(TrafficSignal(str(sid), str(lane), float(x), float(y), np.asarray(st, np.int8))
                 for sid, lane, x, y, st in zip(rows["signal_id"], rows["lane_id"], rows["stop_x"], rows["stop_y"],
                                                rows["state"]))


def lane_heading(clip: Clip, sig: TrafficSignal) -> float:
    """Direction (rad) of the signal's controlled lane at its point nearest the stop point,
    NaN when the clip's map lacks that lane."""
    for m in clip.map:
        if m.element_id == sig.lane_id and m.kind == "lane_center" and len(m.xs) >= 2:
            pts = np.stack([m.xs, m.ys], -1)
            j = int(np.argmin(np.hypot(pts[:, 0] - sig.stop_x, pts[:, 1] - sig.stop_y)))
            a, b = (j, j + 1) if j + 1 < len(pts) else (j - 1, j)
            return float(np.arctan2(pts[b, 1] - pts[a, 1], pts[b, 0] - pts[a, 0]))
    return float("nan")


def state_index(name: object, *, file: object = None, clip: object = None, field: str = "state") -> int:
    """State index of a source's state name (None → unknown); an unknown name is refused."""
    if name is None:
        return 0
    key = name.decode() if isinstance(name, bytes) else str(name)
    if key not in STATE_NAMES:
        raise Rad2InputError(f"unknown traffic-light state {key!r}; expected one of {sorted(STATE_NAMES)}", file=file,
                             clip=clip, field=field)
    return STATE_NAMES[key]


def hold_states(times: np.ndarray, states: np.ndarray, dt: float) -> np.ndarray:
    """States (K, T_src) observed at ``times`` (T_src,) s onto the grid of step ``dt`` from
    ``times[0]`` (as :func:`rad2cli.data.sources.common.resample_tracks` builds it): each grid
    step takes the last state observed at or before it (a signal holds its state until the
    next observation). Returns (K, T) int8."""
    times = np.asarray(times, np.float64)
    states = np.asarray(states, np.int8).reshape(-1, times.size)
    rel = times - times[0]
    n_out = int(np.floor(rel[-1] / dt + 1e-6)) + 1
    grid = np.arange(n_out) * dt
    src = np.clip(np.searchsorted(rel, grid + 1e-3 * dt, side="right") - 1, 0, times.size - 1)  # as resample_tracks
    return states[:, src]
