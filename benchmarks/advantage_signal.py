"""How much the advantages of finished rl runs say about the choices they credit (issue 30).

For each run, the decisions its buffer holds at the end (the last ``buffer_batches``
batches, kept groups only) with the rule labels the anchor buffered beside them: Pearson's
correlation between each decision's advantage and the rule teacher's verdict on its
choice (the z-score of the chosen candidate's label among its M,
``rad2cli.rl.credit.chosen_label_z``), by objective, pooled over the buffer. It is the
buffer-wide reading of the per-batch ``adv/label_corr`` metric, for runs made before that
metric existed. Runs without buffered labels (``rule_mix=0``) are reported as such.

    RAD2_HOME=... python benchmarks/advantage_signal.py RUN [RUN ...]

Prints JSON: per run its credit rule and, by objective (all, safety, efficiency), the
decisions, the correlation, the mean verdict of the choices and that of the teacher's
own picks (the most a choice can score).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def buffer_signal(batches: list[dict]) -> dict:
    """By objective: decisions, corr(advantage, verdict) and the mean verdict of the choices
    and of the teacher's picks over the buffered ``batches`` (dicts with advantage, chosen,
    objective, rule_label): the run's own metric (:func:`~rad2cli.rl.credit.label_signal_metrics`)
    on each part of the pooled buffer."""
    from rad2cli.rl.credit import chosen_label_z, label_signal_metrics

    cat = {k: np.concatenate([np.asarray(b[k]) for b in batches]) for k in ("advantage", "chosen", "objective",
                                                                             "rule_label")}
    z = chosen_label_z(cat["rule_label"], cat["chosen"])
    best = chosen_label_z(cat["rule_label"], None)
    a, obj = cat["advantage"], cat["objective"]
    out = {}
    for name, part in (("all", np.ones(len(a), bool)), ("safety", obj == 0), ("efficiency", obj == 1)):
        m = label_signal_metrics(a[part], z[part], obj[part], best[part])
        rnd = lambda k: round(m[k], 4) if k in m else None  # noqa: E731
        out[name] = {"decisions": int(part.sum()), "verdict_mean": rnd("adv/chosen_label_z"),
                     "teacher_verdict_mean": rnd("adv/best_label_z")}
        if "adv/label_corr" in m:
            out[name]["corr"] = rnd("adv/label_corr")
    return out


def main() -> None:
    from rad2cli.models.checkpoint import read_training_state
    from rad2cli.rl.recipe import RLRecipe
    from rad2cli.tracking.runs import find_run

    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    a = ap.parse_args()
    out = {}
    for r in a.runs:
        info = find_run(r)
        st = read_training_state(Path(info["path"]) / "checkpoints" / "training_state.pt", RLRecipe.STATE_KEYS)
        batches = [b for b in st.get("buffer") or [] if "rule_label" in b]
        row = {"credit": (info.get("config") or {}).get("credit", "rollout")}
        row.update(buffer_signal(batches) if batches else {"note": "no rule labels buffered (rule_mix = 0)"})
        out[info["id"]] = row
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
