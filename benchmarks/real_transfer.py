"""The sim-to-real report: planners trained on synthetic logs, evaluated on every real sample.

    python benchmarks/real_transfer.py --generator PRETRAIN_RUN --rl RL_RUN [--shared ../shared/data]
                                       [--dataset real] [--reingest] [--seed 0]

Ingests every real sample under ``--shared`` with ``rad2 ingest auto`` into one merged
dataset (``--dataset``, default ``real``; an existing one is reused unless ``--reingest``, and
``NAME@VERSION`` names an earlier version),
then evaluates on all its clips:

- ``IL``: the pretrain run's generator, a random candidate per decision;
- ``RAD-2``: the rl run at the defaults (its G + trained D, argmax);
- ``scorer``: the rl run's G with its supervised scorer (``checkpoints/scorer.safetensors``)
  as the discriminator, argmax;
- ``pdm``, ``constant_velocity``, ``log_replay``: the simulator's baselines.

Closed-loop rows per clip source (``clips.source``: av2, av2-sensor, womd, scenarionet)
and overall: CR, AF-CR, off-road (OR), Safety@1, EP-Mean, EP@1.0. Open-loop ADE (m): the
first sample of the generator a planner uses (the pretrain run's for IL, the rl run's for
RAD-2 and the scorer; not the discriminator's pick), constant velocity, 0 for log replay,
none for PDM. Prints JSON, then the Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from rad2cli.errors import Rad2InputError

METRICS = ("CR", "AF-CR", "OR", "Safety@1", "EP-Mean", "EP@1.0")
PLANNERS = {"IL (random candidate)": "IL", "rad2": "RAD-2", "G + scorer": "scorer", "pdm": "pdm",
            "constant_velocity": "constant_velocity", "log_replay": "log_replay"}
"""Planner names in the eval tables → the report's names, in the report's order."""


def real_dataset(shared: Path, name: str, reingest: bool):
    """The merged dataset of every real sample under ``shared`` (ingested when absent)."""
    from rad2cli.data.store import list_datasets, open_dataset
    from rad2cli.recipes.ingest import ingest_auto

    if not reingest and (name.split("@")[0].split(":")[0] in {d.name for d in list_datasets()}):
        return open_dataset(name)  # NAME, or NAME@VERSION for an earlier ingest
    if not shared.is_dir():
        raise Rad2InputError("no real samples here (pass --shared)", file=shared)
    _, merged = ingest_auto([shared], name)
    return open_dataset(merged[0].ref if merged else name)


def open_loop_ade(gen, clips, by_source: dict[str, str], seed: int) -> dict[str, dict[str, float]]:
    """Mean ADE (m) of the generator's first sample and of constant velocity, per source and overall."""
    from rad2cli.recipes.evaluate import EvalConfig, open_loop_samples

    out: dict[str, dict[str, float]] = {}
    pooled: dict[str, list] = {"generator": [], "constant_velocity": []}
    for src in sorted(set(by_source.values())):
        part = [c for c in clips if by_source[c.clip_id] == src]
        s = open_loop_samples(gen, part, EvalConfig(), seed)
        out[src] = {k: float(np.nanmean(s[k]["ade"])) for k in pooled}
        for k in pooled:
            pooled[k].append(s[k]["ade"])
    out["overall"] = {k: float(np.nanmean(np.concatenate(v))) for k, v in pooled.items()}
    return out


def closed_loop_rows(rollouts: pd.DataFrame, by_source: dict[str, str]) -> pd.DataFrame:
    """Closed-loop metrics per (source, planner) and overall, from the eval runs' rollouts."""
    from rad2cli.sim.results import metrics_table

    roll = rollouts.assign(source=rollouts.clip_id.map(by_source))
    parts = [metrics_table(roll).assign(source="overall")]
    parts += [metrics_table(sub).assign(source=src) for src, sub in roll.groupby("source", sort=True)]
    df = pd.concat(parts, ignore_index=True)
    return df[df.clips == "all"].reset_index(drop=True)


def report(cl: pd.DataFrame, ade: dict, sources: list[str]) -> list[dict]:
    """One row per (source, planner): the closed-loop metrics and the open-loop ADE."""
    rows = []
    for src in [*sources, "overall"]:
        for key, label in PLANNERS.items():
            r = cl[(cl.source == src) & (cl.planner == key)]
            if r.empty:
                continue
            gen = {"IL": "il", "RAD-2": "rl", "scorer": "rl"}.get(label)
            a = (ade[gen][src]["generator"] if gen else ade["rl"][src]["constant_velocity"]
                 if label == "constant_velocity" else 0.0 if label == "log_replay" else None)
            rows.append({"source": src, "planner": label, "clips": int(r.n.iloc[0]),
                         **{m: float(r[m].iloc[0]) for m in METRICS}, "ADE": a})
    return rows


def markdown(rows: list[dict]) -> str:
    head = ["source", "planner", "clips", *METRICS, "ADE (m)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        vals = [r["source"], r["planner"], str(r["clips"]), *(f"{r[m]:.3f}" for m in METRICS),
                "–" if r["ADE"] is None else f"{r['ADE']:.2f}"]
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines)


def run(a) -> dict:
    from rad2cli.recipes.evaluate import EvalConfig, evaluate
    from rad2cli.engine.checkpoints import run_checkpoint
    from rad2cli.models.checkpoint import load_generator
    from rad2cli.tracking.runs import find_run

    il_info, rl_info = find_run(a.generator), find_run(a.rl)
    if rl_info.get("command") != "rl":
        raise Rad2InputError(f"run {a.rl} is not an rl run", field="rl")
    scorer = Path(rl_info["path"]) / "checkpoints" / "scorer.safetensors"
    if not scorer.is_file():
        raise Rad2InputError(f"rl run {rl_info['id']} saved no supervised scorer", file=scorer, field="rl")
    ds = real_dataset(a.shared, a.dataset, a.reingest)
    by_source = dict(zip(ds.clips_table.clip_id, ds.clips_table.source))
    main_id, _, _ = evaluate(rl_info["id"], ds.ref, seed=a.seed)
    sc_id, _, _ = evaluate(rl_info["id"], ds.ref, seed=a.seed, discriminator=scorer, cfg=EvalConfig(baselines=()))
    roll = [pd.read_parquet(Path(find_run(r)["path"]) / "results" / "rollouts.parquet") for r in (main_id, sc_id)]
    roll[1] = roll[1][roll[1].planner == "G + scorer"]
    cl = closed_loop_rows(pd.concat(roll, ignore_index=True), by_source)
    clips = ds.clips()
    ade = {"il": open_loop_ade(load_generator(run_checkpoint(il_info)), clips, by_source, a.seed),
           "rl": open_loop_ade(load_generator(run_checkpoint(rl_info)), clips, by_source, a.seed)}
    sources = sorted(set(by_source.values()))
    return {"benchmark": "real_transfer", "dataset": ds.ref, "generator_run": il_info["id"], "rl_run": rl_info["id"],
            "eval_runs": [main_id, sc_id], "clips_per_source": {s: list(by_source.values()).count(s) for s in sources},
            "rows": report(cl, ade, sources)}


def main(argv=None) -> int:
    default = os.environ.get("RAD2_SHARED_DATA") or str(Path(__file__).resolve().parents[2] / "shared" / "data")
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--generator", required=True, help="pretrain run (the IL planner)")
    ap.add_argument("--rl", required=True, help="rl run (RAD-2 and its supervised scorer)")
    ap.add_argument("--shared", type=Path, default=Path(default), help="folder of the real samples")
    ap.add_argument("--dataset", default="real", help="name of the merged real dataset")
    ap.add_argument("--reingest", action="store_true", help="ingest again even if the dataset exists")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    try:
        out = run(a)
    except Rad2InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(out, indent=1))
    print(markdown(out["rows"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
