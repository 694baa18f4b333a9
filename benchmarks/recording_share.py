"""Share of a run's time spent on its Rerun recording, at the defaults. Prints JSON.

Runs ``rad2 sim run`` (pdm) and, given a pretrain run, ``rad2 eval`` on the same clips
with the default ``--record 8`` and with ``--record 0``; the difference is the cost of
tracing and writing the recording.

    RAD2_HOME=... python benchmarks/recording_share.py --dataset demo [--clips 64] [--pretrain RUN]
"""

from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--clips", type=int, default=64)
    ap.add_argument("--pretrain", default=None)
    a = ap.parse_args()
    from rad2cli.recipes.simulate import simulate

    out = {"benchmark": "recording_share", "clips": a.clips, "target_share": 0.10}
    simulate(a.dataset, ["pdm"], clips=8, record=0)  # warm-up (imports, allocator)
    for name, fn in [("sim_run_pdm", lambda r: simulate(a.dataset, ["pdm"], clips=a.clips, record=r))]:
        t = time.perf_counter(); fn(0); base = time.perf_counter() - t
        t = time.perf_counter(); fn(8); rec = time.perf_counter() - t
        out[name] = {"record_0_s": round(base, 2), "record_8_s": round(rec, 2), "share": round((rec - base) / rec, 3)}
    if a.pretrain:
        from rad2cli.recipes.evaluate import EvalConfig, evaluate

        def ev(r):
            evaluate(a.pretrain, a.dataset, clips=a.clips, cfg=EvalConfig(record=r, baselines=()))
        t = time.perf_counter(); ev(0); base = time.perf_counter() - t
        t = time.perf_counter(); ev(8); rec = time.perf_counter() - t
        out["eval"] = {"record_0_s": round(base, 2), "record_8_s": round(rec, 2), "share": round((rec - base) / rec, 3)}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
