"""The supervised scorer with its own scene encoders against one reading the generator's
(``RLConfig.disc_encoder`` own / shared, issue 31 part 2); prints one JSON object.

Per seed and encoder, exactly as ``rad2 rl`` trains the scorer D starts from (RLRecipe's
``train_supervised_scorer``: the pretrained generator rolled out with a random candidate on
``scorer_clips`` train clips, every candidate labelled by the rule score, a seeded D fitted
by BCE), from the same pretrained generator and curated dataset. Scored on the
**validation share** of the train subsets (``load_rl_data``; the eval subsets are never
read):

  closed loop    G + argmax of the scorer on every validation clip: CR, Safety@1, EP@1.0
                 and P = 2·Safety@1 + EP@1.0 (what RL's model selection reads), beside
                 G with a random candidate (the imitation baseline);
  ranking        on the decisions of a random-candidate rollout of the validation clips,
                 against their rule labels: regret (best label − label of the scorer's
                 argmax, mean over decisions), pairwise accuracy (candidate pairs whose
                 labels differ by > 0.05, ordered right by the score), BCE;
  seconds        the scorer's training time (its D steps re-encode the stored decisions:
                 a shared D runs G's encoder without gradients instead of its own with).

    RAD2_HOME=... python benchmarks/disc_encoder_quality.py --dataset demo-curated \\
        --generator PRETRAIN_RUN --seeds 0 --scorer-steps 300 --scorer-clips 64
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


class _NoRun:
    """What RLRecipe needs of a run when only its scorer and evaluations are used."""

    id, info = "disc-encoder-quality", {}


def ranking(rec, scorer, seed: int) -> dict:
    """Regret, pairwise accuracy and BCE of ``scorer`` against rule labels on the decisions
    of a random-candidate rollout of the validation clips."""
    import torch

    from rad2cli.sim.rollout import run_closed_loop

    scene = rec.scenes["val"]
    planner = rec.planner(rec.pretrained, None, "val-data")
    res, _ = run_closed_loop(scene, planner, rec.env_cfg, scene_idx=np.arange(scene.num_clips), select="uniform",
                             seed=seed + 7, provider=rec.providers["val"], record_candidates=True)
    log = res.decision_log
    data = {k: getattr(log, k) for k in ("scene_idx", "step", "pose", "motion", "candidates", "agent_feats",
                                         "agent_kind", "agent_mask")}
    labels = rec.rule_labels("val", data)
    logits = []
    with torch.inference_mode():
        for lo in range(0, len(labels), 64):
            rows = np.arange(lo, min(lo + 64, len(labels)))
            logits.append(scorer.logits(rec.observe("val", data, rows), torch.from_numpy(log.candidates[rows])).numpy())
    z = np.concatenate(logits).astype(np.float64)
    pick = z.argmax(1)
    regret = labels.max(1) - labels[np.arange(len(labels)), pick]
    dl, dz = labels[:, :, None] - labels[:, None, :], z[:, :, None] - z[:, None, :]
    pairs = dl > 0.05
    bce = np.mean(np.logaddexp(0, z) - labels * z)
    return {"decisions": int(len(labels)), "regret": round(float(regret.mean()), 4),
            "pair_accuracy": round(float((dz[pairs] > 0).mean()), 4), "bce": round(float(bce), 4),
            "label_mean": round(float(labels.mean()), 4)}


def closed_loop(rec, gen, disc, name: str, select: str) -> dict:
    from rad2cli.rl.tables import composite

    table, _, _ = rec.evaluate_policy("val", gen, disc, name, select=select)
    row = table[(table.planner == name) & (table.clips == "all")].iloc[0]
    return {"CR": round(float(row["CR"]), 4), "Safety@1": round(float(row["Safety@1"]), 4),
            "EP@1.0": round(float(row["EP@1.0"]), 4), "P": round(composite(table, name), 4), "clips": int(row["n"])}


def one_seed(args, seed: int) -> dict:
    import torch

    from rad2cli.engine.checkpoints import run_checkpoint
    from rad2cli.models.checkpoint import load_generator
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.data import load_rl_data
    from rad2cli.rl.recipe import RLRecipe
    from rad2cli.tracking.runs import find_run

    torch.set_num_threads(args.threads)
    info = find_run(args.generator)
    ckpt = run_checkpoint(info)
    out = {}
    for enc in args.encoders:
        # disc_init "random": the untrained D that the default ("scorer") fits its scorer from
        cfg = RLConfig(disc_encoder=enc, disc_init="random", scorer_steps=args.scorer_steps,
                       scorer_clips=args.scorer_clips, candidates=args.candidates, sample_steps=args.steps,
                       val_clips=args.val_clips)
        ds, data = load_rl_data(args.dataset, cfg, seed)
        rec = RLRecipe(ds.ref, info["id"], cfg, seed, _NoRun())
        rec.setup(data, load_generator(ckpt).eval(), ckpt)
        t0 = time.perf_counter()
        scorer, stats = rec.train_supervised_scorer()
        row = {"seconds": round(time.perf_counter() - t0, 1), **{k: round(v, 4) for k, v in stats.items()}}
        scorer = scorer.eval()
        row["ranking"] = ranking(rec, scorer, seed)
        row["closed_loop"] = closed_loop(rec, rec.pretrained, scorer, "G + supervised scorer", "argmax")
        if "IL" not in out:
            out["IL"] = {"closed_loop": closed_loop(rec, rec.pretrained, None, "IL (random candidate)", "uniform")}
        out[enc] = row
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="curated dataset (rad2 curate)")
    ap.add_argument("--generator", required=True, help="pretrain run")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--encoders", nargs="+", default=["own", "shared"], choices=["own", "shared"])
    ap.add_argument("--scorer-steps", type=int, default=1000)
    ap.add_argument("--scorer-clips", type=int, default=256)
    ap.add_argument("--val-clips", type=int, default=24, help="validation clips per objective")
    ap.add_argument("--candidates", "-M", type=int, default=32)
    ap.add_argument("--steps", "-K", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    t0 = time.perf_counter()
    out = {"dataset": a.dataset, "generator": a.generator, "scorer_steps": a.scorer_steps,
           "scorer_clips": a.scorer_clips, "seeds": {}}
    for s in a.seeds:
        out["seeds"][s] = one_seed(a, s)
        print(json.dumps({"seed": s, **out["seeds"][s]}), file=sys.stderr, flush=True)  # partial results as they come
    out["seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
