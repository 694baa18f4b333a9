"""Closed-loop simulation on the local backend vs Ray with 1 and 2 workers. Prints JSON.

For each planner (PDM, and the generator planner: a default-size generator with random
weights, ``--candidates`` M, ``--steps`` K) and each backend (``local``: this process; ``ray1``/``ray2``: a local Ray instance with 1 / 2 workers,
one CPU and one torch thread each): clips/s and env-steps/s of ``closed_loop`` over
``--clips`` synthetic clips in chunks of ``--batch`` environments, the median and the
spread (min, max) of ``--runs`` timed runs after one warm-up run. ``cold``: each timed
run reads a fresh copy of the dataset (new reference-BEV cache, as in ``rad2 sim run``);
``--warm``: the same copy again (the worker's cache kept, as in RL batches over the same
clips: what sharding clips stably buys). The local backend runs torch at
``--local-threads`` (default 1, like a worker; with 2 threads on a loaded machine OpenMP's
spin-waiting made the generator planner 20x slower). Also: the ray2/ray1 speedup; the overhead per
task (round trip of a no-op task, median over 40, and the bytes of a chunk's spec and
result as pickled); per backend and planner, each task's wall time per chunk, the CPU
time it got as a share of its wall time (under 1: the cores are shared with other work)
and ``busy_fraction`` (task time over workers × elapsed: the driver's scheduling
overhead and idle workers); ``projected_speedup_on_free_cores``: 2 × the ratio of CPU
seconds per chunk (1 worker over 2) × the ratio of busy fractions (2 over 1), i.e. the
2-worker speedup were both cores free, from quantities measured here; the load average, since the machine is shared.

    MALLOC_MMAP_THRESHOLD_=1073741824 MALLOC_TRIM_THRESHOLD_=1073741824 \\
    python benchmarks/backends.py [--clips 8] [--batch 2] [--runs 3] [--planners pdm generator]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _noop(x):
    return x


def _timed_chunk(spec):
    """run_chunk, with the task's wall and CPU seconds (pickled by value: this is __main__)."""
    from rad2cli.engine.closed_loop import run_chunk

    w, c = time.perf_counter(), time.process_time()
    r = run_chunk(spec)
    return r, time.perf_counter() - w, time.process_time() - c


def _stats(xs):
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", type=int, default=6)
    ap.add_argument("--batch", type=int, default=1, help="environments per chunk (task)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--planners", nargs="+", default=["pdm", "generator"])
    ap.add_argument("--candidates", type=int, default=8)
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--backends", nargs="+", default=["local", "ray1", "ray2"])
    ap.add_argument("--local-threads", type=int, default=1,
                    help="torch threads of the local backend (workers use 1; 0: torch's default)")
    ap.add_argument("--warm", action="store_true", help="also time a second run on the same copy (caches kept)")
    args = ap.parse_args()

    import ray

    from rad2cli.backends import LocalBackend, RayBackend
    from rad2cli.data.sources.synthetic import generate
    from rad2cli.data.store import Dataset, write_dataset
    from rad2cli.models.checkpoint import save_checkpoint
    from rad2cli.models.generator import Generator
    from rad2cli.sim.env import EnvConfig
    from rad2cli.engine.closed_loop import PlannerSpec, _WORKER_CACHE, chunk_specs, closed_loop, run_chunk

    tmp = Path(tempfile.mkdtemp(prefix="rad2-bench-backends-"))
    clips = list(generate(args.clips, seed=11))
    copies = [write_dataset(f"b{i}", clips, source="synthetic", root=tmp / "datasets").path
              for i in range(args.runs + 2)]
    import torch

    if args.local_threads:
        torch.set_num_threads(args.local_threads)
    torch.manual_seed(0)
    gen = Generator()
    ckpt = save_checkpoint(gen, tmp / "gen.safetensors")
    cfg = EnvConfig(plan=gen.plan_cfg, obs=gen.obs_cfg, bev=gen.bev_cfg)
    specs = {"pdm": PlannerSpec("pdm"),
             "generator": PlannerSpec("generator", "uniform", checkpoint=str(ckpt.resolve()),
                                      candidates=args.candidates, steps=args.steps)}
    ids = [c.clip_id for c in clips]

    import pandas as pd

    def once(be, planner, path):
        """closed_loop's work, through be.map, with each task's wall and CPU time."""
        chunks = chunk_specs(ids, [specs[planner]], cfg, batch=args.batch, dataset_path=str(Path(path).resolve()))
        t = time.perf_counter()
        got = be.map(_timed_chunk, chunks)
        dt = time.perf_counter() - t
        df = pd.concat([r.tables[0] for r, _, _ in got], ignore_index=True)
        busy.append((dt, sum(w for _, w, _ in got), sum(c for _, _, c in got)))
        return dt, int(df.steps.sum()), df

    out = {"clips": args.clips, "batch": args.batch, "chunks": -(-args.clips // args.batch), "runs": args.runs,
           "candidates": args.candidates, "steps": args.steps, "cpus": os.cpu_count(),
           "torch_threads_local": torch.get_num_threads(), "results": {}}
    tables = {}
    for name in args.backends:
        if name == "local":
            be = LocalBackend()
        else:
            ray.init(num_cpus=int(name[3:]), include_dashboard=False, log_to_driver=False,
                     object_store_memory=200 * 1024**2)
            be = RayBackend(num_workers=int(name[3:]))
        res = {}
        for planner in args.planners:
            busy = []
            _WORKER_CACHE["providers"].clear()
            once(be, planner, copies[-1])  # warm-up: imports, planner built, first rasters
            cold, warm = [], []
            for r in range(args.runs):
                dt, steps, df = once(be, planner, copies[r])
                cold.append((dt, steps))
                if args.warm:
                    dt, steps, _ = once(be, planner, copies[r])
                    warm.append((dt, steps))
            tables.setdefault(planner, []).append(df)
            busy = busy[1:]  # not the warm-up
            workers = 1 if name == "local" else int(name[3:])
            res[planner + "_tasks"] = {
                "task_wall_s_per_chunk": statistics.median(b[1] for b in busy) / out["chunks"],
                "task_cpu_s_per_chunk": statistics.median(b[2] for b in busy) / out["chunks"],
                "cpu_share_of_task_wall": statistics.median(b[2] / b[1] for b in busy),
                "busy_fraction": statistics.median(b[1] / (workers * b[0]) for b in busy)}
            res[planner] = {k: {"clips_per_s": _stats([args.clips / d for d, _ in v]),
                                "env_steps_per_s": _stats([s / d for d, s in v])}
                            for k, v in (("cold", cold), ("warm", warm)) if v}
        if name != "local":
            t = []
            for _ in range(40):
                t0 = time.perf_counter()
                be.map(_noop, [0])
                t.append(time.perf_counter() - t0)
            res["task_round_trip_ms"] = 1e3 * statistics.median(t)
            be.close()
            ray.shutdown()
        out["results"][name] = res
    for planner in args.planners:  # closed_loop itself, on the local backend, for the reference table
        ref, _, _ = closed_loop(None, [specs[planner]], cfg, dataset=copies[0], clip_ids=ids, batch=args.batch, seed=0)
        tables[planner].append(ref)
    for planner, ts in tables.items():  # same seed: same table on every backend
        out.setdefault("identical_tables", {})[planner] = all(t.equals(ts[0]) for t in ts[1:])
    res_keys = ("cold", "warm") if args.warm else ("cold",)
    if "ray1" in out["results"] and "ray2" in out["results"]:
        r1, r2 = out["results"]["ray1"], out["results"]["ray2"]
        # what 2 workers would give with 2 free cores: 2 × (CPU per chunk, 1 worker / 2 workers)
        # × (busy fraction, 2 workers / 1 worker): contention-free scaling of this design
        out["projected_speedup_on_free_cores"] = {
            p: 2 * r1[p + "_tasks"]["task_cpu_s_per_chunk"] / r2[p + "_tasks"]["task_cpu_s_per_chunk"]
            * r2[p + "_tasks"]["busy_fraction"] / r1[p + "_tasks"]["busy_fraction"] for p in args.planners}
        out["speedup_ray2_over_ray1"] = {
            p: {k: out["results"]["ray2"][p][k]["clips_per_s"]["median"] / out["results"]["ray1"][p][k]["clips_per_s"]["median"]
                for k in res_keys} for p in args.planners}
    spec = chunk_specs(ids, [specs["generator"]], cfg, batch=args.batch, dataset_path=str(Dataset(copies[0]).path))[0]
    out["spec_bytes"] = len(pickle.dumps(spec))
    out["result_bytes_pdm"] = len(pickle.dumps(run_chunk(chunk_specs(ids, [specs["pdm"]], cfg, batch=args.batch,
                                                                     dataset_path=str(copies[0]))[0])))
    out["loadavg"] = os.getloadavg()
    import shutil

    shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
