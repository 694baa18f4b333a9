"""RAD-2 against its baselines over seeds (the headline numbers of ``rad2 rl``).

Runs ``rad2 rl`` once per seed on a curated dataset from one pretrain run and prints JSON:
per method (RAD-2 best/last, IL, G + untrained D, G + supervised scorer, PDM) the mean ±
std over seeds of the paper's Tab. 1 columns (safety metrics on safety/eval, efficiency
metrics on efficiency/eval), and the relative CR cut of RAD-2 against IL and against the
supervised scorer (the discriminator's starting point under ``--disc-init scorer``), and a
paired test on the same safety/eval clips: how many clips collide under one policy and
not the other (per seed, pooled), with McNemar's exact two-sided p-value — with ~128
clips a seed's CR moves by ±0.04 by chance, and the discordant clips say whether two
policies that score alike really differ.

    RAD2_HOME=... python benchmarks/rl_results.py --dataset demo-curated --generator PRETRAIN_RUN \
        --seeds 0 1 2 --batches 30 [--set key=value ...]

or, to aggregate ``rad2 rl`` runs made separately (e.g. one per core, in parallel):

    RAD2_HOME=... python benchmarks/rl_results.py --from-runs RUN0 RUN1 RUN2

and, for runs made with ``--no-baselines``, the baselines of other rl runs of the same seeds
(the same pretrained generator, dataset and scorer settings give the same baselines):

    RAD2_HOME=... python benchmarks/rl_results.py --from-runs RUN0 RUN1 RUN2 --baselines-from B0 B1 B2
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import pandas as pd


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset")
    ap.add_argument("--generator")
    ap.add_argument("--from-runs", nargs="+", default=None, help="aggregate these finished rl runs instead")
    ap.add_argument("--baselines-from", nargs="+", default=None,
                    help="with --from-runs: take the baseline rows (every method but rad2) of these rl runs, by seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--batches", type=int, default=30)
    ap.add_argument("--set", action="append", default=[], help="RLConfig override key=value")
    ap.add_argument("--plot", default=None, help="PNG of CR (safety/eval) and EP@1.0 (efficiency/eval) against "
                                                 "batches, mean ± std over the seeds, with IL's level")
    a = ap.parse_args()

    from rad2cli.overrides import apply_overrides
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import train_rl
    from rad2cli.tracking.runs import find_run

    heads, runs, rolls = [], [], []
    t0 = time.perf_counter()
    if a.from_runs:
        for r in a.from_runs:
            info = find_run(r)
            res = Path(info["path"]) / "results"
            heads.append(pd.read_parquet(res / "headline.parquet").assign(seed=info["seed"]))
            rolls.append(pd.read_parquet(res / "rollouts.parquet").assign(seed=info["seed"]))
            runs.append(info["id"])
        a.seeds = [int(h["seed"].iloc[0]) for h in heads]
        a.batches = find_run(runs[0])["config"].get("batches")
        for r in a.baselines_from or []:
            info = find_run(r)
            if info["seed"] not in a.seeds:
                ap.error(f"--baselines-from {r}: seed {info['seed']} is not a seed of --from-runs")
            res = Path(info["path"]) / "results"
            h, ro = pd.read_parquet(res / "headline.parquet"), pd.read_parquet(res / "rollouts.parquet")
            heads.append(h[~h.method.str.startswith("rad2")].assign(seed=info["seed"]))
            rolls.append(ro[~ro.planner.str.startswith("rad2")].assign(seed=info["seed"]))
    else:
        if not (a.dataset and a.generator):
            ap.error("give --dataset and --generator, or --from-runs")
        cfg = apply_overrides(RLConfig(batches=a.batches), a.set, option="--set")
        for s in a.seeds:
            run_id, _, head = train_rl(a.dataset, a.generator, cfg, seed=s)
            heads.append(head.assign(seed=s))
            rolls.append(pd.read_parquet(Path(find_run(run_id)["path"]) / "results" / "rollouts.parquet").assign(seed=s))
            runs.append(run_id)
    allh = pd.concat(heads, ignore_index=True)
    cols = [c for c in allh.columns if c not in ("method", "seed")]
    g = allh.groupby("method", sort=False)[cols]
    out = {"runs": runs, "seeds": a.seeds, "batches": a.batches, "seconds": time.perf_counter() - t0,
           "mean": g.mean().round(4).to_dict(orient="index"), "std": g.std(ddof=0).round(4).to_dict(orient="index")}
    per_seed = allh.pivot(index="seed", columns="method", values="safety CR")
    for m in ("rad2 (best)", "rad2 (last)"):
        for ref, name in (("IL (random candidate)", "IL"), ("G + supervised scorer", "supervised scorer")):
            if m in per_seed and ref in per_seed:
                cut = 1 - per_seed[m] / per_seed[ref]
                out[f"CR cut vs {name}, {m}"] = {"mean": round(float(cut.mean()), 4),
                                                  "std": round(float(cut.std(ddof=0)), 4)}
    roll = pd.concat(rolls, ignore_index=True)
    for m in ("rad2 (last)", "rad2 (best)"):
        for ref in ("G + supervised scorer", "IL (random candidate)"):
            if {m, ref} <= set(roll.planner):
                out[f"paired safety collisions: {m} vs {ref}"] = paired_collisions(roll, m, ref)
    if a.plot:
        _plot(a.plot, runs, allh)
        out["plot"] = a.plot
    print(json.dumps(out, indent=1))


def paired_collisions(roll: pd.DataFrame, a: str, b: str, group: str = "safety", event: str = "collided") -> dict:
    """Collisions (or another boolean column ``event`` of ``roll``) of planners ``a`` and
    ``b`` on the same (seed, clip) rollouts of ``group``: clips where both, only a, only b
    have it, and McNemar's exact two-sided p-value (the discordant clips as fair coin
    flips under "no difference")."""
    from math import comb

    r = roll[roll.group == group]
    x = r[r.planner == a].set_index(["seed", "clip_id"])[event].rename("a")
    y = r[r.planner == b].set_index(["seed", "clip_id"])[event].rename("b")
    j = pd.concat([x, y], axis=1, join="inner").astype(bool)
    only_a, only_b = int((j.a & ~j.b).sum()), int((~j.a & j.b).sum())
    n, k = only_a + only_b, min(only_a, only_b)
    p = min(1.0, 2 * sum(comb(n, i) for i in range(k + 1)) / 2**n) if n else 1.0
    return {"pairs": int(len(j)), "both": int((j.a & j.b).sum()), f"only {a}": only_a, f"only {b}": only_b,
            "mcnemar_exact_p": round(p, 4)}


def _plot(path: str, runs: list[str], heads: pd.DataFrame) -> None:
    from pathlib import Path

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from rad2cli.tracking.runs import find_run

    curves = pd.concat([pd.read_parquet(Path(find_run(r)["path"]) / "results" / "curves.parquet").assign(run=r)
                        for r in runs])
    fig = Figure(figsize=(9, 3.4))
    FigureCanvasAgg(fig)
    for ax, (key, head, title) in zip(fig.subplots(1, 2), (
            ("eval/safety/CR", "safety CR", "CR on safety/eval ↓"),
            ("eval/efficiency/EP@1.0", "efficiency EP@1.0", "EP@1.0 on efficiency/eval ↑"))):
        g = curves.groupby("batch")[key]
        m, sd = g.mean(), g.std(ddof=0).fillna(0.0)
        ax.plot(m.index, m.values, "o-", label=f"RAD-2 (mean ± std, {len(runs)} seeds)")
        ax.fill_between(m.index, m - sd, m + sd, alpha=0.2)
        for meth, style in (("IL (random candidate)", "--"), ("G + supervised scorer", ":")):
            v = heads[heads.method == meth][head]
            if len(v):
                ax.axhline(float(v.mean()), ls=style, color="gray", label=meth)
        ax.set_title(title)
        ax.set_xlabel("batch")
        ax.grid(alpha=0.3)
    fig.axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
