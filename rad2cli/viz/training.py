"""Training curves on the ``train_step`` timeline: ``train/<name>`` Scalars.

Metric names may contain ``/`` (``loss/policy``, ``eval/collision_rate``); each part
becomes an entity-path level so the viewer groups them. Live logging uses
:func:`log_training_scalars`; a finished metrics table (step, name, value; e.g. from
:func:`rad2cli.tracking.runs.read_metrics`) is sent
in one columnar call per metric with :func:`log_metrics_table`.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from rad2cli.viz.recording import Recorder

TIMELINE = "train_step"
ROOT = "train"


def metric_path(name: str) -> str:
    """``"loss/policy"`` → ``"train/loss/policy"`` (each part escaped)."""
    import rerun as rr

    parts = [p for p in str(name).split("/") if p]
    if not parts:
        raise ValueError(f"empty metric name {name!r}")
    return "/".join([ROOT, *(rr.escape_entity_path_part(p) for p in parts)])


def log_training_scalars(rec: Recorder, step: int, values: Mapping[str, float]) -> None:
    """One row per metric at ``train_step = step``."""
    import rerun as rr

    rec.stream.set_time(TIMELINE, sequence=int(step))
    for name, value in values.items():
        rec.stream.log(metric_path(name), rr.Scalars(float(value)))
    rec.mark_training()


def _as_table(df: Any):
    import pyarrow as pa

    if isinstance(df, pa.Table):
        return df
    if hasattr(df, "__arrow_c_stream__") and not hasattr(df, "to_numpy"):
        return pa.table(df)
    return pa.Table.from_pandas(df, preserve_index=False)  # a pandas DataFrame


def log_metrics_table(rec: Recorder, df: Any) -> int:
    """Log a whole metrics table (pyarrow Table or pandas DataFrame with columns
    ``step`` (int), ``name`` (str), ``value`` (float)); rows sorted by step per metric.
    Returns the number of metrics (entities) sent."""
    import pyarrow.compute as pc
    import rerun as rr

    table = _as_table(df)
    missing = {"step", "name", "value"} - set(table.column_names)
    if missing:
        raise ValueError(f"metrics table lacks column(s) {sorted(missing)}")
    names = table.column("name").combine_chunks()
    encoded = pc.dictionary_encode(names) if not hasattr(names, "dictionary") else names
    codes = np.asarray(encoded.indices.to_numpy(zero_copy_only=False))
    labels = encoded.dictionary.to_pylist()
    steps = np.asarray(table.column("step").to_numpy(), dtype=np.int64)
    values = np.asarray(table.column("value").to_numpy(), dtype=np.float64)
    order = np.lexsort((steps, codes))  # group by metric, then by step
    codes, steps, values = codes[order], steps[order], values[order]
    bounds = np.flatnonzero(np.diff(codes)) + 1
    for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, len(codes)]):
        if hi <= lo:
            continue
        rec.stream.send_columns(
            metric_path(labels[codes[lo]]),
            indexes=[rr.TimeColumn(TIMELINE, sequence=steps[lo:hi])],
            columns=rr.Scalars.columns(scalars=values[lo:hi]),
        )
    if len(codes):
        rec.mark_training()
    return int(len(bounds) + 1) if len(codes) else 0
