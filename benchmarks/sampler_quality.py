"""Quality of the truncated sampler against DDIM: pretrain tiny generators both ways on
one synthetic dataset, then score each (sampler, K) variant; prints one JSON object.

Per pretraining seed and variant, on the held-out clips of the run's split:
  best_of_M_ade    open-loop ADE of the best of M candidates (the coverage D chooses from)
  mean_ade         open-loop ADE averaged over all M candidates (not only the first: the
                   truncated sampler's candidate 0 always starts from the largest anchor)
  first_ade        ADE of candidate 0
  closed_loop_cr   closed-loop collision rate in BEV-Warp, one candidate drawn at random per
                   decision (``rad2 eval``'s imitation baseline, log-replay agents)
  closed_loop_off_road  the share of those rollouts that leave the drivable area (a lower
                   CR can come from candidates that leave the road)
and over seeds the mean and std of each, and each variant's ratio to the first variant.

A variant is ``SAMPLER[/ANCHOR_DRAW]:K`` (``ddim:10``, ``ddim:2``, ``truncated:2``,
``truncated/uniform:2``); its model is the one pretrained for that sampler (``--model
sampler=...``), same seed, data and budget. Runs and datasets go to a temporary ``RAD2_HOME`` unless ``--home`` is given.

The issue's study (3 pretraining seeds, the demo-sized data and budget), about an hour per
seed on 2 cores:
  python benchmarks/sampler_quality.py --clips 512 --val-clips 64 --seeds 0 1 2 --epochs 8 \\
      --max-steps 0 --model-size default --open-loop-every 10
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SMALL = ["d_model=64", "num_heads=4", "dit_layers=2", "bev_stem_channels=16,32", "disc_fusion_hidden=64"]
"""``--model-size small``: a generator that pretrains in minutes on 2 cores."""


def open_loop_ades(gen, clips, every: int, m: int, k: int, sampler: str, seed: int,
                   anchor_draw: str | None = None) -> dict:
    """Best-of-M, mean-over-M and first-candidate ADE (m) over every ``every``-th step."""
    import numpy as np
    import torch

    from rad2cli.engine.samples import build_samples, draw
    from rad2cli.sim.metrics import displacement_errors

    ss = build_samples(clips, every, bev_cfg=gen.bev_cfg, obs_cfg=gen.obs_cfg, plan=gen.plan_cfg)
    g = torch.Generator().manual_seed(seed)
    best, mean, first = [], [], []
    for lo in range(0, len(ss), 128):
        obs, target, mask, _ = draw(ss, np.arange(lo, min(lo + 128, len(ss))))
        with torch.inference_mode():
            pred = gen.sample(obs, m, k, generator=g, sampler=sampler, anchor_draw=anchor_draw)
        pred = pred.numpy().astype(np.float64)
        B, M, tp = pred.shape[:3]
        tgt, msk = target.numpy().astype(np.float64), mask.numpy()
        a, _ = displacement_errors(pred.reshape(B * M, tp, 2), np.repeat(tgt, M, 0), np.repeat(msk, M, 0))
        a = a.reshape(B, M)
        ok = ~np.isnan(a).all(1)
        best.append(np.nanmin(a[ok], 1)), mean.append(np.nanmean(a[ok], 1)), first.append(a[ok, 0])
    cat = lambda x: float(np.nanmean(np.concatenate(x)))  # noqa: E731
    return {"best_of_M_ade": cat(best), "mean_ade": cat(mean), "first_ade": cat(first), "samples": len(ss)}


def score(run_id: str, variants: list[tuple[str, int]], args, seed: int) -> dict:
    """Open- and closed-loop numbers of each variant whose sampler this run was trained for."""
    from rad2cli.data.store import open_dataset
    from rad2cli.recipes.evaluate import EvalConfig, evaluate
    from rad2cli.engine.checkpoints import run_checkpoint
    from rad2cli.models.checkpoint import load_generator
    from rad2cli.tracking.runs import find_run

    info = find_run(run_id)
    gen = load_generator(run_checkpoint(info))
    ds = open_dataset(info["config"]["dataset"])
    val = json.loads((Path(info["path"]) / "split.json").read_text())["val"]
    clips = ds.clips(val)
    out = {}
    for sampler, draw, k in variants:
        if sampler != gen.cfg.sampler:
            continue
        row = open_loop_ades(gen, clips, args.open_loop_every, args.candidates, k, sampler, seed, draw)
        if draw is not None and draw != gen.cfg.anchor_draw:  # rad2 eval samples with the model's own draw
            out[f"{sampler}/{draw}:{k}"] = {**row, "closed_loop_cr": None, "closed_loop_ep_mean": None,
                                             "closed_loop_off_road": None}
            continue
        t0 = time.perf_counter()
        cfg = EvalConfig(candidates=args.candidates, sample_steps=k, sampler=sampler, baselines=(), record=0,
                         open_loop_every=10_000)  # one open-loop sample per clip: the closed loop is what we want here
        _, _, cl = evaluate(run_id, cfg=cfg, seed=seed)
        r = cl[(cl.planner == "generator") & (cl.clips == "all")].iloc[0]
        row.update(closed_loop_cr=float(r["CR"]), closed_loop_ep_mean=float(r["EP-Mean"]),
                   closed_loop_off_road=float(r["OR"]), clips=len(val),
                   closed_loop_s=round(time.perf_counter() - t0, 1))
        out[f"{sampler}/{draw}:{k}" if draw else f"{sampler}:{k}"] = row
    return out


def summarise(per_seed: dict[int, dict], variants: list[str]) -> dict:
    keys = ("best_of_M_ade", "mean_ade", "first_ade", "closed_loop_cr", "closed_loop_ep_mean", "closed_loop_off_road")
    out = {}
    for v in variants:
        rows = [per_seed[s][v] for s in per_seed if v in per_seed[s]]
        out[v] = {}
        for k in keys:
            xs = [r[k] for r in rows if r[k] is not None]
            out[v][k] = {"mean": round(statistics.mean(xs), 4) if xs else None,
                         "std": round(statistics.stdev(xs), 4) if len(xs) > 1 else None}
    ref = out[variants[0]]
    for v in variants:
        out[v]["ratio_to_first"] = {k: round(out[v][k]["mean"] / ref[k]["mean"], 3) if ref[k]["mean"] else None
                                    for k in ("best_of_M_ade", "mean_ade")}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=["ddim:10", "ddim:2", "truncated:2", "truncated:1",
                                                      "truncated/uniform:2"],
                    help="SAMPLER[/ANCHOR_DRAW][:K]; a draw other than the model's is scored open loop only")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0], help="pretraining seeds (the data keeps --data-seed)")
    ap.add_argument("--clips", type=int, default=48, help="synthetic clips (ignored with --dataset)")
    ap.add_argument("--dataset", default=None, help="an existing dataset NAME[@VERSION] under --home")
    ap.add_argument("--data-seed", type=int, default=0)
    ap.add_argument("--val-clips", type=int, default=12, help="held-out clips (open and closed loop)")
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--max-steps", type=int, default=300, help="optimiser steps per pretraining (0: all epochs)")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--sample-every", type=int, default=5)
    ap.add_argument("--model-size", choices=["small", "default"], default="small")
    ap.add_argument("--model", nargs="*", default=[], help="further ModelConfig KEY=VALUE (both samplers)")
    ap.add_argument("--candidates", type=int, default=32)
    ap.add_argument("--open-loop-every", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reuse", nargs="*", default=[], metavar="SAMPLER@SEED=RUN",
                    help="score this earlier pretrain run (under --home) instead of pretraining again")
    ap.add_argument("--home", default=None, help="RAD2_HOME for the runs (default: a temporary folder)")
    args = ap.parse_args()
    os.environ["RAD2_HOME"] = args.home or tempfile.mkdtemp(prefix="rad2-sampler-quality-")
    import torch

    torch.set_num_threads(args.threads)
    from rad2cli.recipes.ingest import ingest_synthetic
    from rad2cli.recipes.pretrain import PretrainConfig, model_config, pretrain

    variants = []
    for v in args.variants:  # SAMPLER[/DRAW][:K]
        head, _, k = v.partition(":")
        sampler, _, draw = head.partition("/")
        variants.append((sampler, draw or None, int(k) if k else (2 if sampler == "truncated" else 10)))
    names = [f"{s}/{d}:{k}" if d else f"{s}:{k}" for s, d, k in variants]
    reuse = dict(r.split("=", 1) for r in args.reuse)
    t0 = time.perf_counter()
    ref = args.dataset or ingest_synthetic("sampler-quality", args.clips, args.data_seed, workers=1)[0].ref
    pairs = (SMALL if args.model_size == "small" else []) + list(args.model)
    per_seed, runs, timing = {}, {}, {}
    for seed in args.seeds:
        per_seed[seed] = {}
        for sampler in dict.fromkeys(s for s, _, _ in variants):
            if f"{sampler}@{seed}" in reuse:  # a run of an earlier invocation (same data, budget and seed)
                run_id = runs[f"{sampler} seed {seed}"] = reuse[f"{sampler}@{seed}"]
                per_seed[seed].update(score(run_id, variants, args, seed))
                continue
            cfg = PretrainConfig(epochs=args.epochs, batch_size=args.batch_size, val_clips=args.val_clips,
                                 sample_every=args.sample_every, max_steps=args.max_steps or None,
                                 val_candidates=8, val_samples=128, model=model_config(pairs, sampler))
            t = time.perf_counter()
            run_id = pretrain(ref, cfg, seed=seed)
            timing[f"pretrain {sampler} seed {seed}"] = round(time.perf_counter() - t, 1)
            runs[f"{sampler} seed {seed}"] = run_id
            per_seed[seed].update(score(run_id, variants, args, seed))
    print(json.dumps({
        "dataset": ref, "clips": args.clips if args.dataset is None else None, "val_clips": args.val_clips,
        "seeds": args.seeds, "model": pairs, "max_steps": args.max_steps, "batch_size": args.batch_size,
        "candidates": args.candidates, "variants": names, "summary": summarise(per_seed, names),
        "per_seed": {str(s): v for s, v in per_seed.items()}, "runs": runs, "seconds": timing,
        "total_s": round(time.perf_counter() - t0, 1), "home": os.environ["RAD2_HOME"],
        "load_average_1min": round(os.getloadavg()[0], 2),
    }, indent=1))


if __name__ == "__main__":
    main()
