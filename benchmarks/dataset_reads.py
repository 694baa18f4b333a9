"""Random single-clip reads from a synthetic dataset (default 5,000 clips). Prints JSON.

    python benchmarks/dataset_reads.py [--clips 5000] [--reads 200] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from rad2cli.data.sources.synthetic import generate
from rad2cli.data.store import open_dataset, write_dataset


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", type=int, default=5000)
    ap.add_argument("--reads", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, default=None, help="reuse/keep the dataset under this folder")
    a = ap.parse_args()
    root = a.keep or Path(tempfile.mkdtemp(prefix="rad2-bench-"))
    t0 = time.perf_counter()
    try:
        ds = open_dataset("bench", root)
        write_s = None
    except Exception:
        ds = write_dataset("bench", generate(a.clips, a.seed), source="synthetic", root=root)
        write_s = time.perf_counter() - t0
    ds = open_dataset(ds.ref, root)  # cold open: manifest + clips table
    t_open = time.perf_counter()
    ids = ds.clip_ids
    open_s = time.perf_counter() - t_open
    rng = np.random.default_rng(a.seed)
    order = rng.choice(len(ids), size=a.reads, replace=True)
    times = []
    for i in order:
        t = time.perf_counter()
        c = ds.clip(ids[i])
        times.append(time.perf_counter() - t)
        assert c.clip_id == ids[i]
    times = np.array(times) * 1e3
    size = sum(p.stat().st_size for p in ds.path.iterdir())
    print(json.dumps({
        "benchmark": "dataset_random_clip_reads",
        "clips": len(ids),
        "reads": a.reads,
        "read_ms_mean": round(float(times.mean()), 3),
        "read_ms_p50": round(float(np.median(times)), 3),
        "read_ms_p95": round(float(np.percentile(times, 95)), 3),
        "open_ms": round(open_s * 1e3, 2),
        "generate_and_write_s": None if write_s is None else round(write_s, 2),
        "dataset_bytes": size,
        "target_ms": 20.0,
    }, indent=2))


if __name__ == "__main__":
    main()
