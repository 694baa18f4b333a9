"""RL collection and update speed, split per phase (``rad2 rl``'s own timers).

Runs ``--batches`` batches of ``rad2 rl`` (B = C × G environments, M candidates, K DDIM
steps, H_reuse 8, no evaluation or baselines) and prints JSON: env-steps/s of rollout
collection with the policy in the loop, and seconds per phase (collection, the
discriminator update over the buffer, the generator update on turnover batches), as
medians over batches with min–max, plus the load average.

    RAD2_HOME=... python benchmarks/rl_throughput.py --dataset demo-curated --generator PRETRAIN_RUN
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
    a = ap.parse_args()

    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import train_rl
    from rad2cli.tracking.runs import find_run, read_metrics

    cfg = RLConfig(batches=a.batches, clips_per_batch=a.clips_per_batch, group_size=a.group_size, candidates=a.M,
                   sample_steps=a.K, eval_every=10**6, baselines=False, val_clips=2, eval_clips=2)
    run_id, _, _ = train_rl(a.dataset, a.generator, cfg, seed=0)
    m = read_metrics(find_run(run_id)["path"])
    m = m[m.step <= a.batches]

    def stat(name):
        v = m[m.name == name].value.to_numpy()
        return None if not len(v) else {"median": round(float(np.median(v)), 3), "min": round(float(v.min()), 3),
                                         "max": round(float(v.max()), 3), "n": int(len(v))}

    out = {"run": run_id, "B": a.clips_per_batch * a.group_size, "M": a.M, "K": a.K, "h_reuse": cfg.h_reuse,
           "collect_env_steps_per_s": stat("rollout/env_steps_per_s"), "collect_s": stat("time/collect_s"),
           "disc_update_s": stat("time/disc_update_s"), "gen_update_s": stat("time/gen_update_s"),
           "decisions_per_batch": stat("rollout/decisions"), "load_average": os.getloadavg()}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
