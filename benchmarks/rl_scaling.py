"""The scaling study (issue 30, the paper's Fig. "scale-data"): P = 2·Safety@1 + EP@1.0
against cumulative env-steps for the four ways of training D, mean ± std over seeds.

Variants (``rl_controls.VARIANTS``; every one starts from the same pretrained generator
and the same supervised scorer):

- (a) ``pure``: TC-GRPO alone (no anchor);
- (b) ``anchor_alone``: the supervised anchor alone (``disc_rl=false``);
- (c) ``defaults``: TC-GRPO + anchor;
- (d) ``joint``: (c) with OGO for the generator.

Each run evaluates the validation share and the eval subsets every ``--eval-every``
batches. The validation share is what model selection reads; the eval subsets are
reported only. Env-steps are the simulated steps of the collection rollouts
(``rollout/env_steps``; older runs: env-steps/s × collection seconds), plus the
branches' under ``credit=branch`` (``branch/env_steps``: simulator steps without a
policy call, 17× the rollouts' at the defaults). Writes a PNG with
one panel per share (``--png``) and prints JSON of the curves, the last checkpoint's
metrics and diagnostics, and its paired safety collisions (``rl_controls.paired``).
At ``eval-every`` batch 0 every variant is the supervised scorer: its eval-subset level
(from the runs' baselines) is drawn as a horizontal line.

    RAD2_HOME=... python benchmarks/rl_scaling.py --dataset demo-curated --generator RUN \\
        --seeds 0 1 2 --batches 40 --eval-every 8 --png docs/rl_scaling.png
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rl_controls import paired, run_variant, summarise as summarise_runs  # noqa: E402

PAIRS = (("defaults", "anchor_alone"), ("joint", "defaults"))
"""The paired comparisons at the last checkpoint, each changing one term: TC-GRPO's own
share and OGO's ((a) is compared with the scorer it starts from, as every variant is)."""

LABELS = {"pure": "(a) TC-GRPO alone", "anchor_alone": "(b) anchor alone", "defaults": "(c) TC-GRPO + anchor",
          "joint": "(d) joint (+ OGO)"}


def env_steps_per_batch(metrics: pd.DataFrame) -> pd.Series:
    """Simulated steps of each batch's collection, indexed by batch (1-based): the
    rollouts' and, under ``credit=branch``, the branches' (``branch/env_steps``)."""
    by = metrics.pivot_table(index="step", columns="name", values="value", aggfunc="last")
    steps = by["rollout/env_steps"] if "rollout/env_steps" in by else by["rollout/env_steps_per_s"] * by["time/collect_s"]
    return steps + by["branch/env_steps"] if "branch/env_steps" in by else steps


def run_curve(run_id: str) -> pd.DataFrame:
    """(batch, env_steps, val P, eval P, val safety CR, eval safety CR) at each evaluation."""
    from rad2cli.tracking.runs import find_run, read_metrics

    info = find_run(run_id)
    curves = pd.read_parquet(Path(info["path"]) / "results" / "curves.parquet")
    cum = env_steps_per_batch(read_metrics(info["path"])).sort_index().cumsum()
    return pd.DataFrame({
        "batch": curves["batch"].to_numpy(),
        "env_steps": cum.reindex(curves["batch"]).to_numpy(),
        "val_P": curves["val/composite"].to_numpy(),
        "eval_P": (2 * curves["eval/safety/Safety@1"] + curves["eval/efficiency/EP@1.0"]).to_numpy(),
        "val_safety_CR": curves["val/safety/CR"].to_numpy(),
        "eval_safety_CR": curves["eval/safety/CR"].to_numpy(),
    })


def scorer_level(run_id: str) -> float | None:
    """Eval-subset P of the supervised scorer D starts from (the run's baselines), if evaluated
    (``main`` draws the mean over the first variant's seeds)."""
    from rad2cli.tracking.runs import find_run

    h = pd.read_parquet(Path(find_run(run_id)["path"]) / "results" / "headline.parquet").set_index("method")
    if "G + supervised scorer" not in h.index:
        return None
    row = h.loc["G + supervised scorer"]
    return float(2 * row["safety Safety@1"] + row["efficiency EP@1.0"])


def summarise(curves: list[pd.DataFrame]) -> pd.DataFrame:
    """Mean ± std over seeds at each evaluation batch (env-steps averaged over seeds)."""
    t = pd.concat([c.assign(seed=i) for i, c in enumerate(curves)])
    g = t.groupby("batch")
    out = g.mean(numeric_only=True).drop(columns="seed")
    for k in ("val_P", "eval_P", "val_safety_CR", "eval_safety_CR"):
        out[k + "_std"] = g[k].std(ddof=0)
    return out.reset_index()


def plot(summary: dict[str, pd.DataFrame], scorer: float | None, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
    for ax, key, name in ((axes[0], "val_P", "validation share (selects)"),
                          (axes[1], "eval_P", "eval subsets (reported only)")):
        for v, s in summary.items():
            x = s["env_steps"] / 1e3
            ax.plot(x, s[key], marker="o", label=LABELS.get(v, v))
            ax.fill_between(x, s[key] - s[key + "_std"], s[key] + s[key + "_std"], alpha=0.15)
        if key == "eval_P" and scorer is not None:
            ax.axhline(scorer, color="grey", ls="--", lw=1, label="supervised scorer (start)")
        ax.set_title(name)
        ax.set_xlabel("cumulative env-steps (thousands)")
        ax.set_ylabel("P = 2·Safety@1 + EP@1.0")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--generator", required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--batches", type=int, default=40)
    ap.add_argument("--eval-every", type=int, default=8)
    ap.add_argument("--variants", nargs="+", default=list(LABELS), choices=list(LABELS))
    ap.add_argument("--set", action="append", default=[], help="RLConfig override key=value for every variant")
    ap.add_argument("--reuse", action="store_true", help="take finished rl runs of the same settings and seed")
    ap.add_argument("--png", type=Path, default=Path("rl_scaling.png"))
    a = ap.parse_args()
    t0 = time.perf_counter()
    summary, runs, last, rolls = {}, {}, {}, {}
    for i, v in enumerate(a.variants):
        runs[v] = run_variant(v, a.dataset, a.generator, a.seeds, a.batches, a.set, baselines=i == 0,
                              reuse=a.reuse, eval_every=a.eval_every)
        summary[v] = summarise([run_curve(r) for r in runs[v]])
        last[v], rolls[v] = summarise_runs(runs[v])
    levels = [x for x in (scorer_level(r) for r in runs[a.variants[0]]) if x is not None]
    scorer = float(np.mean(levels)) if levels else None  # the mean over seeds, as the curves are
    title = (f"{a.dataset}, {len(a.seeds)} seed(s), {a.batches} batches, " + (" ".join(a.set) or "defaults"))
    plot(summary, scorer, a.png, title)
    out = {"seeds": a.seeds, "batches": a.batches, "eval_every": a.eval_every, "set": a.set, "png": str(a.png),
           "scorer_eval_P": scorer, "runs": runs,
           "last": {v: {k: x for k, x in s.items() if k != "runs"} for v, s in last.items()},
           "paired_last": paired(rolls, PAIRS, rolls[a.variants[0]]),
           "curves": {v: s.round(4).to_dict(orient="list") for v, s in summary.items()},
           "seconds": round(time.perf_counter() - t0, 1)}
    print(json.dumps(out, indent=1, default=lambda x: None if isinstance(x, float) and np.isnan(x) else x))


if __name__ == "__main__":
    main()
