"""Metrics log cost over a long run: append-in-parts vs rewriting one file per flush.

Simulates ``--flushes`` flushes of ``--rows`` rows each (an RL run logging ~25 metrics
per step, a flush every 2 s) and prints JSON: total write seconds, the mean cost of the
first and last 10% of flushes (flat for parts, growing for the rewrite), the files
left, and the time to read the whole table back.

    MALLOC_MMAP_THRESHOLD_=1073741824 MALLOC_TRIM_THRESHOLD_=1073741824 \
        .venv/bin/python benchmarks/metrics_log.py --flushes 1000 --rows 50
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rad2cli.tracking.metrics_log import METRICS_SCHEMA, MetricsWriter, metric_files, read_metrics_table  # noqa: E402


def _batches(flushes: int, rows: int):
    names = [f"metric/{i}" for i in range(rows)]
    for f in range(flushes):
        yield f, {n: float(f + i) for i, n in enumerate(names)}


def parts(folder: Path, flushes: int, rows: int) -> list[float]:
    w = MetricsWriter(folder / "metrics", flush_every_s=1e9)  # flush by hand, as the 2 s clock would
    cost = []
    for step, values in _batches(flushes, rows):
        w.log(step, values)
        t = time.perf_counter()
        w.flush()
        cost.append(time.perf_counter() - t)
    return cost


def rewrite(folder: Path, flushes: int, rows: int) -> list[float]:
    """The previous scheme: concatenate everything, write metrics.parquet whole."""
    tables, cost = [], []
    for step, values in _batches(flushes, rows):
        t = time.perf_counter()
        tables.append(pa.table({"step": [step] * len(values), "name": list(values), "value": list(values.values())},
                               schema=METRICS_SCHEMA))
        tmp = folder / "metrics.parquet.tmp"
        pq.write_table(pa.concat_tables(tables), tmp)
        os.replace(tmp, folder / "metrics.parquet")
        cost.append(time.perf_counter() - t)
    return cost


def _summary(cost: list[float], folder: Path) -> dict:
    k = max(1, len(cost) // 10)
    t = time.perf_counter()
    n = read_metrics_table(folder).num_rows
    return {"write_s": round(sum(cost), 3), "first10pct_flush_ms": round(1e3 * float(np.mean(cost[:k])), 3),
            "last10pct_flush_ms": round(1e3 * float(np.mean(cost[-k:])), 3), "files": len(metric_files(folder)),
            "rows": n, "read_s": round(time.perf_counter() - t, 4)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flushes", type=int, default=1000)
    ap.add_argument("--rows", type=int, default=50)
    a = ap.parse_args()
    out = {"flushes": a.flushes, "rows_per_flush": a.rows}
    for name, fn in (("parts", parts), ("rewrite", rewrite)):
        with tempfile.TemporaryDirectory() as d:
            cost = fn(Path(d), a.flushes, a.rows)
            out[name] = _summary(cost, Path(d))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
