"""``rad2 ablate --preset M`` cells on the local backend vs Ray with 1 and 2 workers. Prints JSON.

A throw-away ``RAD2_HOME`` gets a 24-clip synthetic dataset and a tiny pretrain run (the
test fixture's sizes); then the M preset (candidates 8 .. 128, ``--seeds`` seeds, ``--clips``
clips, no baselines, no recording, K = 2) is run with ``fresh=True`` (every cell evaluated)
on each backend: ``local`` (this process, one torch thread like a worker, after a warm-up
cell so imports are not counted), ``ray1`` / ``ray2`` (1 / 2 worker actors on one local Ray
instance with 2 CPUs, started once beforehand: ``ray_start_s``). Each Ray wall time
includes what a user pays per ablation: starting the worker actors (a torch import each)
and their first cell's imports and model load.

Reported: wall seconds per backend; ``cells_s``: from the first cell submitted to the last
cell's result (the driver's fixed work — reuse lookup, tables, plots, recording — left
out); speedups, ``overhead_per_task_s`` = (ray1 wall − local
wall) / tasks (one worker does the same work as the local loop, so the difference is Ray's
cost per cell, start-up amortised), the round trip of a no-op task (median of 40), the
pickled size of a cell task, whether the tables are identical, and the load average (the
machine is shared).

    MALLOC_MMAP_THRESHOLD_=1073741824 MALLOC_TRIM_THRESHOLD_=1073741824 OMP_NUM_THREADS=1 \\
    python benchmarks/ablate_backend.py [--clips 4] [--seeds 2]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _noop(x):
    return x


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args()

    home = Path(tempfile.mkdtemp(prefix="rad2-bench-ablate-"))
    os.environ["RAD2_HOME"] = str(home)
    cli = lambda *a: subprocess.run([sys.executable, "-m", "rad2cli.cli.main", *map(str, a)],  # noqa: E731
                                    capture_output=True, text=True, check=True)
    cli("ingest", "synthetic", "--clips", 24, "--seed", 3, "--name", "tiny", "--workers", 1)
    cli("pretrain", "--dataset", "tiny", "--epochs", 1, "--max-steps", 8, "--batch-size", 8, "--val-clips", 4,
        "--model", "d_model=32", "--model", "dit_layers=1", "--model", "fusion_layers=1")
    pre = sorted(p.name for p in (home / "runs").iterdir() if "-pretrain-" in p.name)[-1]

    import ray
    import torch

    from rad2cli.ablate import AblateConfig, ablate, parse_grids
    from rad2cli.backends import RayBackend

    torch.set_num_threads(1)
    fixed = ("baselines=", "record=0", "sample_steps=2")
    cfg = AblateConfig(base=pre, grid=parse_grids([], "M"), clips=args.clips, seeds=args.seeds, eval_set=fixed)
    tasks = len(cfg.cells()) * cfg.seeds
    ablate(AblateConfig(base=pre, grid=(("candidates", ("4",)),), clips=1, eval_set=fixed))  # warm-up: imports

    walls, tables, cells_s = {}, {}, {}

    def timed(name, **kw):
        """Wall of ablate(); ``cells_s``: from the first cell submitted to the last cell's result
        (without the driver's fixed work: reuse lookup, tables, plots, recording)."""
        marks = []
        t = time.perf_counter()
        _, s, _ = ablate(cfg, fresh=True, on_event=lambda kind, info: kind == "status" and marks.append((time.perf_counter(), info["text"])), **kw)
        walls[name], tables[name] = time.perf_counter() - t, s
        start = next(m for m, msg in marks if msg.startswith("cell 1/") or " cell runs on " in msg)
        cells_s[name] = max(m for m, msg in marks if msg.endswith(" done")) - start

    timed("local")
    t = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=200 * 1024**2)
    ray_start = time.perf_counter() - t
    for n in (1, 2):
        timed(f"ray{n}", backend="ray", workers=n)
    be = RayBackend(num_workers=1)
    be.map(_noop, [0])
    rt = []
    for _ in range(40):
        t = time.perf_counter()
        be.map(_noop, [0])
        rt.append(time.perf_counter() - t)
    be.close()
    ray.shutdown()

    from rad2cli.ablate import CellTask

    task = CellTask(runner="eval", ablation="20261216-000000-ablate-abcd", base=pre, assignments=("candidates=128",),
                    seed=0, dataset=None, clips=args.clips, budget=None, eval_set=fixed,
                    tag={"key": "0" * 16, "cell": "candidates=128", "seed": 0, "ablation": "x"}, clips_group="all",
                    planner=None, home=str(home), argv=("rad2", "ablate"), position=(4, 10))
    drop = lambda df: df.drop(columns=["runs"])  # noqa: E731 - the child run ids differ, nothing else may
    out = {
        "preset": "M", "cells": len(cfg.cells()), "seeds": cfg.seeds, "tasks": tasks, "clips": args.clips,
        "cpus": os.cpu_count(), "wall_s": walls, "cells_s": cells_s, "ray_start_s": ray_start,
        "speedup_ray2_over_local": walls["local"] / walls["ray2"],
        "speedup_ray2_over_ray1": walls["ray1"] / walls["ray2"],
        "cells_speedup_ray2_over_ray1": cells_s["ray1"] / cells_s["ray2"],
        "overhead_per_task_s": (walls["ray1"] - walls["local"]) / tasks,
        "noop_task_round_trip_ms": 1e3 * statistics.median(rt),
        "cell_task_bytes": len(pickle.dumps(task)),
        "identical_tables": all(drop(tables[k]).equals(drop(tables["local"])) for k in ("ray1", "ray2")),
        "loadavg": os.getloadavg(),
    }
    import shutil

    shutil.rmtree(home, ignore_errors=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
