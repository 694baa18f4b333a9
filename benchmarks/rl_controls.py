"""The RL controls, each changing one term, paired over (seed, clip) (issue 30).

Runs ``rad2 rl`` once per (variant, seed) from one pretrained generator on one curated
dataset and prints JSON: per variant the mean ± std over seeds of the eval subsets'
safety CR, Safety@1 and EP@1.0 (efficiency) and of P = 2·Safety@1 + EP@1.0 on the
validation share (what model selection reads), the discriminator diagnostics averaged
over the run (each term's gradient norm before the shared clip, clip fraction, approx.
KL, the overshoot share, clip fraction by buffer age), and paired comparisons on the same
safety/eval rollouts with McNemar's exact p (``rl_results.paired_collisions``):

- TC-GRPO's own share: ``defaults`` (TC-GRPO + anchor) against ``anchor_alone``
  (``disc_rl=false``: only that term off, the entropy bonus on in both);
- the entropy bonus: ``defaults`` against ``no_entropy``;
- pure RL: ``pure`` (``rule_mix=0``) against the supervised scorer it starts from;
- joint: ``joint`` (``ogo=true``) against ``defaults``;
- a non-privileged anchor: ``cv_anchor`` (``rule_labels=cv``) against ``defaults``, and
  the branch-credit recipes on it: ``cv_branch_group_prox_mix2`` against its anchor alone
  ``cv_branch_anchor_alone_mix2`` and ``cv_branch_group_prox_pure`` (no anchor, from the
  CV scorer) against that scorer; ``cv_branch_group_prox_mix2_joint`` (OGO on, G trained
  too) against ``cv_branch_group_prox_mix2``;
- D reading G's scene tokens: ``shared_encoder`` (``disc_encoder=shared``, its own
  supervised scorer too) against ``defaults``;
- the reward and update options: ``eff_penalty`` (a collision on an efficiency clip costs
  1 of r_eff), ``filter_rel`` (groups filtered at 0.1 × their objective's reward std) and
  ``pg_age`` (the TC-GRPO term on decisions at most 1 batch old) and ``z_floor`` (the
  scores' spread taken as at least 0.02 in exploration and the ratio), each against
  ``defaults``;
- the signal TC-GRPO can use: ``oracle_pure`` (``credit=oracle``: each decision's
  advantage is the rule teacher's verdict on its choice, a privileged control) against
  ``pure``, at larger steps (``oracle_pure_lr1e-4``, ``…3e-4``), in label units
  (``oracle_gap_pure``, ``credit=oracle_gap``), and ``oracle`` and ``oracle_gap`` (with the
  anchor) against ``defaults`` and ``anchor_alone``;
- counterfactual credit from the simulator itself: ``branch_pure`` (``credit=branch``: each
  decision's advantage is its choice's reward against other candidates' driven from the
  same state, ``rad2cli.rl.branch``) against ``pure`` and ``oracle_gap_pure``, at a larger
  step (``branch_pure_lr1e-4``), and
  ``branch`` (with the anchor) against ``defaults``, ``anchor_alone`` and
  ``branch_anchor_alone`` (the anchor alone on the decisions the branches keep: the one
  term TC-GRPO); ``branch_group_pure`` and ``branch_group`` train every branched
  candidate (``branch_objective=group``, the expected gradient over the branched set)
  against ``branch_pure`` and ``branch``, and ``branch_group`` against ``branch_anchor_alone``;
  ``branch_group_prox_mix2`` weighs the anchor 2 instead of 10 (TC-GRPO's gradient then
  leads the anchor's, not the other way round) against ``branch_anchor_alone_mix2``, the
  same anchor alone;
- the drivable area: ``off_road`` (``off_road=fail``: leaving the road counts as a
  collision in r_coll, vetoes a candidate in the rule labels and fails Safety@1 in the
  validation score) against ``defaults``.

Each variant's off-road rate on both eval subsets is reported beside its CR: at the
defaults neither the reward nor the rule labels see the drivable area, so a lower CR can
come from leaving the road. The efficiency clips get their own paired collisions (``paired_efficiency_collisions``):
under ``rad2 curate --objective category`` many of them collide; and paired EP@1.0
(``paired_efficiency_ep_reached``: the clips whose progress ratio reaches 1.0 under one
planner and not the other).

Each variant is paired with the baselines of its own supervised scorer: those of the
finished rl run of the same seed, generator, dataset and scorer (its config's
``scorer_key``) that evaluated them. Of the variants given, the first of each scorer's
settings (``rad2cli.rl.scorer.scorer_settings``: ``cv_anchor`` trains its scorer on CV
labels, ``shared_encoder`` its own) evaluates them; the others reuse them. A variant with
no such run has no pairs against IL and its scorer, and the JSON says so.

    RAD2_HOME=... python benchmarks/rl_controls.py --dataset demo-curated --generator PRETRAIN_RUN \\
        --seeds 0 1 2 --batches 8 --variants defaults anchor_alone no_entropy pure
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
from rl_results import paired_collisions  # noqa: E402

PURE = ["rule_mix=0", "disc_lr=3e-5"]
"""No anchor, at the step size measured for pure TC-GRPO."""
GROUP = ["credit=branch", "branch_objective=group"]
PROX = [*GROUP, "ratio_ref=proximal"]
VARIANTS = {
    "defaults": [],
    "anchor_alone": ["disc_rl=false"],
    "no_entropy": ["entropy=false"],
    "pure": PURE,
    "cv_anchor": ["rule_labels=cv"],
    "joint": ["ogo=true"],
    "dual_clip": ["dual_clip=3"],
    "interval": ["credit=interval"],
    "to_go": ["credit=to_go"],
    "to_go_pure": [*PURE, "credit=to_go"],
    "shared_encoder": ["disc_encoder=shared"],
    "eff_penalty": ["eff_collision_penalty=1"],
    "filter_rel": ["filter_rel=0.1"],
    "pg_age": ["pg_max_age=1"],
    "z_floor": ["z_std_floor=0.02"],
    "off_road": ["off_road=fail"],
    "oracle_pure": [*PURE, "credit=oracle"],
    "oracle": ["credit=oracle"],
    "oracle_gap": ["credit=oracle_gap"],
    "oracle_gap_pure": [*PURE, "credit=oracle_gap"],
    "oracle_pure_lr1e-4": ["rule_mix=0", "disc_lr=1e-4", "credit=oracle"],
    "oracle_pure_lr3e-4": ["rule_mix=0", "disc_lr=3e-4", "credit=oracle"],
    "branch_pure": [*PURE, "credit=branch"],
    "branch": ["credit=branch"],
    "branch_anchor_alone": ["disc_rl=false", "credit=branch"],
    "branch_pure_lr1e-4": ["rule_mix=0", "disc_lr=1e-4", "credit=branch"],
    "branch_group_pure": [*PURE, *GROUP],
    "branch_group": GROUP,
    "branch_group_prox_pure": [*PURE, *PROX],
    "branch_group_prox": PROX,
    "branch_group_prox_pure_effpen": [*PURE, *PROX, "eff_collision_penalty=1"],
    "branch_group_prox_mix2": [*PROX, "rule_mix=2"],
    "branch_anchor_alone_mix2": ["disc_rl=false", "credit=branch", "rule_mix=2"],
    "cv_branch_group_prox_mix2": [*PROX, "rule_mix=2", "rule_labels=cv"],
    "cv_branch_anchor_alone_mix2": ["disc_rl=false", "credit=branch", "rule_mix=2", "rule_labels=cv"],
    "cv_branch_group_prox_pure": [*PURE, *PROX, "rule_labels=cv"],
    "cv_branch_group_prox_mix2_joint": [*PROX, "rule_mix=2", "rule_labels=cv", "ogo=true"],
}
"""Each variant's overrides of the defaults (``pure`` at the step size measured for it)."""

PAIRS = (("defaults", "anchor_alone"), ("defaults", "no_entropy"), ("joint", "defaults"),
         ("cv_anchor", "defaults"), ("dual_clip", "defaults"), ("interval", "defaults"), ("to_go", "defaults"),
         ("to_go_pure", "pure"), ("shared_encoder", "defaults"), ("eff_penalty", "defaults"), ("filter_rel", "defaults"),
         ("pg_age", "defaults"), ("z_floor", "defaults"), ("off_road", "defaults"),
         ("oracle_pure", "pure"), ("oracle_pure_lr1e-4", "oracle_pure"), ("oracle_pure_lr3e-4", "oracle_pure"),
         ("oracle", "defaults"), ("oracle", "anchor_alone"), ("oracle_gap_pure", "oracle_pure"),
         ("oracle_gap_pure", "pure"), ("oracle_gap", "defaults"), ("oracle_gap", "anchor_alone"),
         ("branch_pure", "pure"), ("branch_pure", "oracle_gap_pure"), ("branch", "defaults"), ("branch", "anchor_alone"),
         ("branch", "branch_anchor_alone"), ("branch_anchor_alone", "anchor_alone"),
         ("branch_pure_lr1e-4", "branch_pure"), ("branch_pure_lr1e-4", "pure"),
         ("branch_group_pure", "branch_pure"), ("branch_group_pure", "pure"), ("branch_group", "branch"),
         ("branch_group", "branch_anchor_alone"), ("branch_group_prox_pure", "branch_group_pure"),
         ("branch_group_prox", "branch_group"), ("branch_group_prox", "branch_anchor_alone"),
         ("branch_group_prox_pure_effpen", "branch_group_prox_pure"),
         ("branch_group_prox_mix2", "branch_anchor_alone_mix2"), ("branch_group_prox_mix2", "branch_group_prox_pure"),
         ("branch_anchor_alone_mix2", "branch_anchor_alone"),
         ("cv_branch_group_prox_mix2", "cv_branch_anchor_alone_mix2"), ("cv_branch_group_prox_mix2", "cv_anchor"),
         ("cv_branch_anchor_alone_mix2", "cv_anchor"), ("cv_branch_group_prox_mix2", "branch_group_prox_mix2"),
         ("cv_branch_group_prox_pure", "branch_group_prox_pure"),
         ("cv_branch_group_prox_pure", "cv_branch_group_prox_mix2"),
         ("cv_branch_group_prox_mix2_joint", "cv_branch_group_prox_mix2"))
DIAGNOSTICS = ("disc/grad_norm", "disc/grad_norm/pg", "disc/grad_norm/anchor", "disc/grad_norm/entropy",
               "disc/clip_fraction", "disc/approx_kl", "disc/neg_overshoot_share", "disc/beta", "disc/ratio_max_dev",
               "disc/score_spread", "disc/grad_cos_halves/pg", "disc/grad_cos_halves/anchor",
               "adv/label_corr", "adv/label_corr/safety", "adv/label_corr/efficiency", "adv/chosen_label_z",
               "branch/env_steps", "branch/informative_share", "time/branch_s")


def runs_with_baselines() -> dict[str, str]:
    """Scorer key → the newest finished rl run of that supervised scorer (its config's
    ``scorer_key``) that evaluated the baselines."""
    from rad2cli.tracking.runs import list_runs

    found = {}
    for info in list_runs(command="rl", status="finished"):  # oldest first: the newest wins
        c = info.get("config") or {}
        if c.get("baselines", True) and c.get("scorer_key"):
            found[c["scorer_key"]] = info["id"]
    return found


def finished_run(dataset: str, generator: str, cfg, seed: int) -> str | None:
    """The newest finished rl run of exactly these settings (``--reuse``), or None. A key
    an older run's config lacks counts as the field's default (it predates the field); a
    run that evaluated the baselines also serves one that need not (the same training), and
    one that did not serves one that must where a finished run of its scorer did
    (``baseline_runs`` finds them)."""
    from dataclasses import asdict

    from rad2cli.rl.config import RLConfig

    from rad2cli.data.store import open_dataset
    from rad2cli.tracking.runs import find_run, list_runs

    want = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    default = asdict(RLConfig())
    ref, gen = open_dataset(dataset).ref, find_run(generator)["id"]
    found, scored = None, runs_with_baselines()
    for info in list_runs(command="rl", status="finished"):
        c = info.get("config") or {}
        if (info.get("seed") == seed and c.get("dataset") == ref and c.get("generator_run") == gen
                and all(c.get(k, default[k]) == v for k, v in want.items() if k != "baselines")
                and (c.get("baselines", default["baselines"]) or not want["baselines"]
                     or c.get("scorer_key") in scored)):
            found = info["id"]
    return found


def variant_config(name: str, batches: int, extra: list[str], baselines: bool = True, eval_every: int | None = None):
    """The RLConfig of variant ``name``: the defaults at ``batches``, then ``extra`` (every
    variant's ``--set``), then the variant's own overrides."""
    from rad2cli.overrides import apply_overrides
    from rad2cli.rl.config import RLConfig

    return apply_overrides(RLConfig(batches=batches, eval_every=eval_every or batches, baselines=baselines),
                           [*extra, *VARIANTS[name]], option="--set")


def first_of_each_scorer(variants: list[str], batches: int, extra: list[str]) -> list[bool]:
    """Per variant, whether it is the first in ``variants`` with its supervised scorer's
    settings (``scorer_settings`` of its RLConfig): that one evaluates the baselines."""
    from rad2cli.rl.scorer import scorer_settings

    seen, out = [], []
    for v in variants:
        key = scorer_settings(variant_config(v, batches, extra))
        out.append(key not in seen)
        seen.append(key)
    return out


def run_variant(name: str, dataset: str, generator: str, seeds: list[int], batches: int, extra: list[str],
                baselines: bool, reuse: bool = False, eval_every: int | None = None) -> list[str]:
    from rad2cli.rl.train import train_rl

    cfg = variant_config(name, batches, extra, baselines, eval_every)
    runs = []
    for s in seeds:
        old = finished_run(dataset, generator, cfg, s) if reuse else None
        runs.append(old or train_rl(dataset, generator, cfg, seed=s)[0])
    return runs


def mean_std(values: pd.Series) -> dict:
    """Mean and population std over seeds, rounded as every table of these scripts prints them."""
    return {"mean": round(float(values.mean()), 4), "std": round(float(values.std(ddof=0)), 4)}


def summarise(runs: list[str]) -> tuple[dict, pd.DataFrame]:
    """(metrics and diagnostics, mean ± std over the runs; the runs' rollouts with a seed column)."""
    from rad2cli.tracking.runs import find_run, read_metrics

    rows, rolls, diag = [], [], []
    for r in runs:
        info = find_run(r)
        res = Path(info["path"]) / "results"
        h = pd.read_parquet(res / "headline.parquet").set_index("method")
        curves = pd.read_parquet(res / "curves.parquet")
        last = h.loc["rad2 (last)"]
        roll = pd.read_parquet(res / "rollouts.parquet")
        eff = roll[(roll.planner == "rad2 (last)") & (roll.group == "efficiency")]
        saf = roll[(roll.planner == "rad2 (last)") & (roll.group == "safety")]
        rows.append({"safety CR": last["safety CR"], "safety Safety@1": last["safety Safety@1"],
                     "efficiency EP@1.0": last["efficiency EP@1.0"],
                     "efficiency CR": float(eff.collided.mean()) if len(eff) else float("nan"),
                     # at the defaults neither the reward nor the rule labels see the drivable area:
                     # a D can buy a lower CR by leaving the road where G offers such candidates
                     "safety off-road": float(saf.off_road.mean()) if len(saf) else float("nan"),
                     "efficiency off-road": float(eff.off_road.mean()) if len(eff) else float("nan"),
                     "safety collided or off-road": float((saf.collided | saf.off_road).mean()) if len(saf)
                     else float("nan"),
                     "val P (last)": float(curves["val/composite"].iloc[-1]),
                     # off-road counted as unsafe whatever the run's off_road (runs before it: NaN)
                     "val P on road (last)": float(curves["val/composite_on_road"].iloc[-1])
                     if "val/composite_on_road" in curves else float("nan")})
        m = read_metrics(info["path"])
        d = {k: float(m[m.name == k].value.mean()) for k in DIAGNOSTICS if (m.name == k).any()}
        for k in sorted(set(m.name[m.name.str.match(r"disc/age\d+/clip_fraction")])):
            d[k] = float(m[m.name == k].value.mean())
        diag.append(d)
        rolls.append(roll.assign(seed=info["seed"]))
    t = pd.DataFrame(rows)
    dg = pd.DataFrame(diag)
    out = {k: mean_std(t[k]) for k in t}
    out["diagnostics"] = {k: round(float(np.nanmean(dg[k])), 4) for k in dg}
    out["runs"] = runs
    return out, pd.concat(rolls, ignore_index=True)


def baseline_safety_rate(base: pd.DataFrame, column: str = "collided") -> dict:
    """The rate of ``column`` (``collided``: safety CR; ``off_road``) on safety/eval of each
    baseline in ``base`` (the runs that evaluated them), mean ± std over the seeds: the
    rates the variants' "safety CR" and "safety off-road" are comparable with."""
    r = base[(base.group == "safety") & ~base.planner.str.startswith("rad2")]
    per_seed = r.groupby(["planner", "seed"])[column].mean().groupby("planner")
    return {k: mean_std(v) for k, v in per_seed}


def baseline_runs(runs: list[str]) -> list[str | None]:
    """Per run in ``runs``, the newest finished rl run that evaluated the baselines with the
    same supervised scorer (the config's ``scorer_key``, which covers the generator, the
    dataset version, the train clips and the seed): the run itself where it did; None
    where no run did."""
    from rad2cli.tracking.runs import find_run

    with_baselines, out = runs_with_baselines(), []
    for r in runs:
        c = find_run(r).get("config") or {}
        out.append(r if c.get("baselines", True) else with_baselines.get(c.get("scorer_key")))
    return out


def baseline_rollouts(baseline_run_ids: list[str | None]) -> pd.DataFrame:
    """The baselines' rollouts (every planner but rad2's) of ``baseline_run_ids``
    (``baseline_runs``; None skipped), with a seed column."""
    from rad2cli.tracking.runs import find_run

    frames = []
    for b in baseline_run_ids:
        if b is not None:
            info = find_run(b)
            roll = pd.read_parquet(Path(info["path"]) / "results" / "rollouts.parquet")
            frames.append(roll[~roll.planner.str.startswith("rad2")].assign(seed=info["seed"]))
    if not frames:
        return pd.DataFrame(columns=["planner", "group", "seed", "clip_id", "collided", "off_road", "rho"])
    return pd.concat(frames, ignore_index=True)


def paired(rolls: dict[str, pd.DataFrame], pairs, bases: dict[str, pd.DataFrame], group: str = "safety",
           event: str = "collided") -> dict:
    """Paired collisions (McNemar) on ``group``'s eval clips of each variant pair in
    ``pairs`` present in ``rolls`` (variant → rollouts of its runs, ``summarise``), and of
    every variant's last checkpoint against IL and the supervised scorer in ``bases[variant]``
    (``baseline_rollouts`` of its runs: its own scorer's); a variant whose runs found no
    baselines gets no such pair. ``event``: the rollouts' boolean column compared
    (``ep_reached``: progress ratio ρ ≥ 1.0, what EP@1.0 counts)."""
    out = {}
    for x, y in pairs:
        if x in rolls and y in rolls:
            joint = pd.concat([rolls[x].assign(planner=rolls[x].planner + f" [{x}]"),
                               rolls[y].assign(planner=rolls[y].planner + f" [{y}]")])
            out[f"{x} vs {y}"] = paired_collisions(joint, f"rad2 (last) [{x}]", f"rad2 (last) [{y}]", group, event)
    for ref in ("IL (random candidate)", "G + supervised scorer"):
        for v, r in rolls.items():
            base = bases[v]
            if (base.planner == ref).any():
                out[f"{v} vs {ref}"] = paired_collisions(
                    pd.concat([r[r.planner == "rad2 (last)"], base[base.planner == ref]]), "rad2 (last)", ref, group,
                    event)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--generator", required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--batches", type=int, default=8)
    ap.add_argument("--variants", nargs="+", default=["defaults", "anchor_alone", "no_entropy", "pure"],
                    choices=sorted(VARIANTS))
    ap.add_argument("--set", action="append", default=[], help="RLConfig override key=value for every variant")
    ap.add_argument("--reuse", action="store_true", help="take finished rl runs of the same settings and seed")
    a = ap.parse_args()
    t0 = time.perf_counter()
    out, rolls, bases = {"seeds": a.seeds, "batches": a.batches, "set": a.set, "variants": {}, "baselines": []}, {}, {}
    for v, owns in zip(a.variants, first_of_each_scorer(a.variants, a.batches, a.set)):
        runs = run_variant(v, a.dataset, a.generator, a.seeds, a.batches, a.set, baselines=owns, reuse=a.reuse)
        out["variants"][v], rolls[v] = summarise(runs)
        bruns = baseline_runs(runs)
        bases[v] = baseline_rollouts(bruns)
        same = next((g for g in out["baselines"] if g["runs"] == bruns), None)
        if same is None:
            out["baselines"].append(same := {"variants": [], "runs": bruns, "safety CR": baseline_safety_rate(bases[v]),
                                             "safety off-road": baseline_safety_rate(bases[v], "off_road")})
        same["variants"].append(v)
    out["paired_safety_collisions"] = paired(rolls, PAIRS, bases)
    out["paired_efficiency_collisions"] = paired(rolls, PAIRS, bases, "efficiency")
    reached = {v: r.assign(ep_reached=r.rho >= 1.0) for v, r in rolls.items()}
    out["paired_efficiency_ep_reached"] = paired(reached, PAIRS, {v: b.assign(ep_reached=b.rho >= 1.0)
                                                                  for v, b in bases.items()}, "efficiency", "ep_reached")
    out["seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
