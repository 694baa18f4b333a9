"""RL collection and update speed, split per phase (``rad2 rl``'s own timers).

Runs ``--batches`` batches of ``rad2 rl`` (B = C × G environments, M candidates, K DDIM
steps, H_reuse 8, no evaluation or baselines) and prints JSON: env-steps/s of rollout
collection with the policy in the loop, and seconds per phase (collection, the
discriminator update over the buffer, the generator update on turnover batches), as
medians over batches with min–max, plus the load average. D starts from the generator's
head (``disc_init="head"``: no supervised scorer to train first).

    RAD2_HOME=... python benchmarks/rl_throughput.py --dataset demo-curated --generator PRETRAIN_RUN \
        [--setups local ray:1 ray:2] [--clips-per-task 8]

Set OMP_NUM_THREADS=1 so that ``local`` uses one core like one Ray worker.

``--setups``: one run per setup, ``local`` or ``ray:N`` (N Ray workers on a local
instance), same seed and tasks; the first ``--warmup`` batches are left out of the medians
(a Ray worker reads and packs the train scene and builds the planner on its first task).
Prints each setup's numbers, the speed-up of each against the first, and the Ray
overhead per task: (collection time on Ray with one worker − local) / tasks.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--generator", required=True)
    ap.add_argument("--batches", type=int, default=9)
    ap.add_argument("--clips-per-batch", type=int, default=16)
    ap.add_argument("--group-size", type=int, default=4)
    ap.add_argument("-M", type=int, default=32)
    ap.add_argument("-K", type=int, default=10)
    ap.add_argument("--clips-per-task", type=int, default=8)
    ap.add_argument("--setups", nargs="+", default=["local"])
    ap.add_argument("--warmup", type=int, default=1)
    a = ap.parse_args()
    results = [run_setup(a, s) for s in a.setups]
    out = {"setups": results}
    base = results[0]["collect_env_steps_per_s"]["median"]
    out["speedup_vs_first"] = {r["setup"]: round(r["collect_env_steps_per_s"]["median"] / base, 3) for r in results}
    by = {r["setup"]: r for r in results}
    if "local" in by and "ray:1" in by:
        tasks = -(-a.clips_per_batch // a.clips_per_task)
        out["ray_overhead_per_task_s"] = round((by["ray:1"]["collect_s"]["median"] - by["local"]["collect_s"]["median"])
                                               / tasks, 3)
    print(json.dumps(out, indent=1))


def run_setup(a, setup: str) -> dict:
    """One rl run on ``setup`` ("local" or "ray:N"); medians of its batches after the warm-up."""
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import train_rl
    from rad2cli.tracking.runs import find_run, read_metrics

    backend, _, workers = setup.partition(":")
    cfg = RLConfig(batches=a.batches, clips_per_batch=a.clips_per_batch, group_size=a.group_size, candidates=a.M,
                   sample_steps=a.K, eval_every=10**6, baselines=False, val_clips=2, eval_clips=2, disc_init="head",
                   backend=backend, workers=int(workers) if workers else None, clips_per_task=a.clips_per_task)
    run_id, _, _ = train_rl(a.dataset, a.generator, cfg, seed=0)
    m = read_metrics(find_run(run_id)["path"])
    m = m[(m.step > a.warmup) & (m.step <= a.batches)]

    def stat(name):
        v = m[m.name == name].value.to_numpy()
        return None if not len(v) else {"median": round(float(np.median(v)), 3), "min": round(float(v.min()), 3),
                                         "max": round(float(v.max()), 3), "n": int(len(v))}

    return {"setup": setup, "run": run_id, "B": a.clips_per_batch * a.group_size, "M": a.M, "K": a.K,
            "h_reuse": cfg.h_reuse, "clips_per_task": a.clips_per_task,
            "collect_env_steps_per_s": stat("rollout/env_steps_per_s"), "collect_s": stat("time/collect_s"),
            "disc_update_s": stat("time/disc_update_s"), "gen_update_s": stat("time/gen_update_s"),
            "decisions_per_batch": stat("rollout/decisions"), "load_average": os.getloadavg()}


if __name__ == "__main__":
    main()
