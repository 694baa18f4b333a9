"""A fixed set of closed-loop rollouts, hashed array by array: the check that a change left
the simulator's rollouts bit for bit as they were (run it before and after, compare).

Planners: the three baselines, a pretrain run's generator (a random candidate) and an rl
run's generator + discriminator (argmax), each at several ``h_reuse`` and with log and IDM
agents, on the first clips of a dataset, through the engine's ``closed_loop`` (chunks of a
few clips). Prints a JSON object: one sha256 per (planner, h_reuse, agents) over every
array of each RolloutResult and the rollouts table's numbers, plus one over all of them.

    RAD2_HOME=HOME .venv/bin/python benchmarks/rollout_fingerprint.py --dataset demo \\
        --pretrain RUN --rl RUN [--clips 6] > fingerprint.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
from dataclasses import fields

import numpy as np


def _closed_loop():
    try:
        from rad2cli.engine.closed_loop import PlannerSpec, closed_loop
    except ImportError:  # the tree before the engine/ package
        from rad2cli.simulate import PlannerSpec, closed_loop
    return PlannerSpec, closed_loop


def _checkpoint(run_id: str) -> str:
    from rad2cli.tracking.runs import find_run

    try:
        from rad2cli.engine.checkpoints import run_checkpoint
    except ImportError:
        from rad2cli.evaluate import run_checkpoint
    return str(run_checkpoint(find_run(run_id)))


def digest_result(res) -> str:
    """sha256 over every array field of a RolloutResult (name, dtype, shape, bytes) and its
    decision log's arrays."""
    h = hashlib.sha256()
    for f in fields(res):
        v = getattr(res, f.name)
        if isinstance(v, np.ndarray):
            h.update(f"{f.name}:{v.dtype}:{v.shape}".encode())
            h.update(np.ascontiguousarray(v).tobytes())
    log = getattr(res, "decision_log", None)
    if log is not None:
        for name, v in sorted(vars(log).items()):
            if isinstance(v, np.ndarray):
                h.update(f"log.{name}:{v.dtype}:{v.shape}".encode())
                h.update(np.ascontiguousarray(v).tobytes())
    return h.hexdigest()


def digest_table(df) -> str:
    """sha256 over a table's column names, numbers (bytes) and strings (joined)."""
    h = hashlib.sha256()
    h.update(",".join(df.columns).encode())
    for c in df.columns:
        v = df[c].to_numpy()
        h.update(v.tobytes() if v.dtype.kind in "biufc" else "|".join(map(str, v)).encode())
    return h.hexdigest()


def fingerprint(dataset: str, pretrain: str, rl: str, clips: int, h_reuse=(1, 8, 12), agents=("log", "idm")) -> dict:
    from rad2cli.data.store import open_dataset
    from rad2cli.models.checkpoint import load_generator
    from rad2cli.sim.env import EnvConfig

    PlannerSpec, closed_loop = _closed_loop()
    ds = open_dataset(dataset)
    ids = list(ds.clips_table.clip_id)[:clips]
    g_ckpt, rl_ckpt = _checkpoint(pretrain), _checkpoint(rl)
    d_ckpt = rl_ckpt.replace("generator_", "discriminator_")
    gen = load_generator(g_ckpt)
    planners = [PlannerSpec("log_replay"), PlannerSpec("constant_velocity"), PlannerSpec("pdm"),
                PlannerSpec("generator", "uniform", checkpoint=g_ckpt, candidates=8),
                PlannerSpec("generator", "argmax", checkpoint=rl_ckpt, candidates=8, discriminator=d_ckpt,
                            label="rad2")]
    out = {}
    for h in h_reuse:
        for a in agents:
            env = EnvConfig(h_reuse=h, agents=a, plan=gen.plan_cfg, obs=gen.obs_cfg, bev=gen.bev_cfg)
            table, _, results = closed_loop(None, planners, env, dataset=ds, clip_ids=ids, seed=3, batch=8,
                                            rollouts=2, keep_results=True)
            for name, _, res in results:
                key = f"{name} h_reuse={h} agents={a}"
                out.setdefault(key, hashlib.sha256())
                out[key].update(digest_result(res).encode())
            out[f"table h_reuse={h} agents={a}"] = hashlib.sha256(digest_table(table).encode())
    digests = {k: v.hexdigest() for k, v in sorted(out.items())}
    digests["all"] = hashlib.sha256("".join(digests.values()).encode()).hexdigest()
    return digests


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="demo")
    ap.add_argument("--pretrain", required=True, help="a pretrain run id")
    ap.add_argument("--rl", required=True, help="an rl run id")
    ap.add_argument("--clips", type=int, default=6)
    args = ap.parse_args()
    print(json.dumps(fingerprint(args.dataset, args.pretrain, args.rl, args.clips), indent=1))


if __name__ == "__main__":
    main()
