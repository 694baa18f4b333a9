"""Curation speed: clips/s of ``rad2 curate`` (the generator drives every clip ``--rollouts``
times with M candidates per decision; B = clips × rollouts environments per chunk).

    RAD2_HOME=... python benchmarks/curate_throughput.py --dataset demo --generator PRETRAIN_RUN \
        --clips 64 --rollouts 8 -M 32 [--backend ray --workers 2 --batch 16]

``--batch`` sets the environments per chunk (= per Ray task); with Ray, chunks smaller
than clips × rollouts let both workers share the work.
"""

from __future__ import annotations

import argparse
import json
import os
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--generator", required=True)
    ap.add_argument("--clips", type=int, default=64)
    ap.add_argument("--rollouts", type=int, default=8)
    ap.add_argument("-M", type=int, default=32)
    ap.add_argument("-K", type=int, default=None)
    ap.add_argument("--backend", default="local")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--batch", type=int, default=64)
    a = ap.parse_args()

    from rad2cli.recipes.curate import CurateConfig, ScreenConfig, curate

    cfg = CurateConfig(rollouts=a.rollouts, candidates=a.M, sample_steps=a.K, clips=a.clips, record=0,
                       screen=ScreenConfig(std_threshold=0.0), backend=a.backend, workers=a.workers, batch=a.batch)
    t0 = time.perf_counter()
    run_id, ds, table, _ = curate(a.dataset, a.generator, cfg, name="bench-curated")
    dt = time.perf_counter() - t0
    print(json.dumps({"run": run_id, "backend": a.backend, "workers": a.workers, "batch": a.batch,
                      "clips": int(len(table)), "rollouts": a.rollouts, "M": a.M, "K": a.K,
                      "seconds": round(dt, 2), "clips_per_s": round(len(table) / dt, 3),
                      "rollouts_per_s": round(len(table) * a.rollouts / dt, 3),
                      "load_average": os.getloadavg()}, indent=1))


if __name__ == "__main__":
    main()
