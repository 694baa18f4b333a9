"""``rad2 curate``: screen clips by the pretrained policy's rollout reward variance (paper
Sec. 4.1 and the RL implementation details).

1. The generator of a pretraining run drives every clip ``rollouts`` times from the same
   initial state, one candidate drawn uniformly at random per decision (the paper's
   protocol), batched as B = clips × rollouts.
2. Per clip: mean and std of the total reward, r_coll and r_eff; collision share; the
   minimum TTC over all rollouts; mean ρ (:func:`clip_statistics`).
3. The screening rule (:func:`screen`, pure): a clip whose reward std is under
   ``std_threshold`` teaches nothing to a group-relative method → dropped ("uniform").
   ``objective="outcome"``: otherwise it is *safety* when any rollout collides or gets
   under ``ttc_margin_s``, else *efficiency* when its mean ρ lies outside the on-pace
   window [``rho_min``, ``rho_max``], else dropped ("on pace": no risk, no lag); a clip
   with both signals is safety. ``objective="category"`` (the paper's order): the clip's
   objective comes first from its category (:func:`clip_categories`), then the outcome
   filter keeps a safety clip whose rollouts collide or come close ("no risk" if not)
   and an efficiency clip that is off pace ("on pace" if not).
4. Each objective is split into disjoint train / eval sets by clip (seeded).
5. The kept clips are written as a new dataset version with four subsets
   (``safety/train``, ``safety/eval``, ``efficiency/train``, ``efficiency/eval``),
   addressable everywhere as ``NAME[@VERSION]:SUBSET``; the manifest names the source
   dataset and the generator run, and carries the screening parameters; the per-clip
   statistics of every screened clip are the ``curation`` table beside the clip tables.

The run saves its resolved config as ``config.toml`` (the screening rule as a ``[screen]``
table, the source dataset, generator run, name and seed under ``[run]``); ``rad2 curate
--config`` re-runs it.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from rad2cli.backends import Execution
from rad2cli.data.objectives import OBJECTIVES
from rad2cli.errors import Rad2InputError
from rad2cli.events import Events, emit
from rad2cli.overrides import FLAT
from rad2cli.sim.defaults import AGENTS, H_REUSE

SPLITS = ("train", "eval")
SUBSETS = tuple(f"{o}/{s}" for o in OBJECTIVES for s in SPLITS)
DROP_REASONS = ("uniform", "on pace", "no risk")
SCREEN_OBJECTIVES = ("outcome", "category")


@dataclass(frozen=True)
class ScreenConfig:
    """The screening rule's thresholds (defaults measured on the embedded data: README)."""

    std_threshold: float = 0.05
    """Clips whose total-reward std over the rollouts is under this are dropped (reward units)."""
    ttc_margin_s: float = 1.0
    """A rollout that gets under this TTC (s) — or collides — marks the clip as safety."""
    rho_min: float = 0.95
    """Below this mean progress ratio a risk-free clip counts as efficiency (lagging)."""
    rho_max: float = 1.10
    """Above this mean progress ratio a risk-free clip counts as efficiency (rushing)."""
    objective: str = "category"
    """How a kept clip's objective is decided: "category" (the paper's order: the clip's
    category, then the outcome filter; module docstring) or "outcome" (from its rollouts
    alone: any collision makes a clip safety)."""
    category_ttc_s: float = 3.0
    """``objective="category"``, a clip of no scenario family (real logs): safety when the
    logged expert's minimum TTC under log replay is under this (s; 3.0 = T_max: any
    projected conflict), else efficiency."""

    def __post_init__(self):
        if self.std_threshold < 0:
            raise Rad2InputError("--std-threshold must be ≥ 0", field="std_threshold")
        if not 0 < self.ttc_margin_s:
            raise Rad2InputError("--ttc-margin must be positive", field="ttc_margin")
        if not 0 <= self.rho_min < self.rho_max:
            raise Rad2InputError("need 0 ≤ --rho-min < --rho-max", field="rho_min")
        if self.objective not in SCREEN_OBJECTIVES:
            raise Rad2InputError(f"--objective must be one of {', '.join(SCREEN_OBJECTIVES)}", field="objective")
        if not self.category_ttc_s > 0:
            raise Rad2InputError("--category-ttc must be positive", field="category_ttc")


@dataclass(frozen=True)
class CurateConfig:
    """``rad2 curate`` settings."""

    rollouts: int = 8
    """Rollouts per clip (the group whose reward spread is screened)."""
    h_reuse: int = H_REUSE
    """Latched execution steps."""
    candidates: int = 32
    """M candidates per decision (one drawn at random)."""
    sample_steps: int | None = None
    """Denoising steps K (None: the sampler's default)."""
    sampler: str | None = None
    """"ddim" or "truncated" (None: the one the generator was pretrained for; the other is refused)."""
    agents: str = AGENTS
    """Other road users: "log" or "idm"."""
    eval_clips: int = 128
    """Eval clips per objective (at most half of the objective's kept clips)."""
    batch: int = 64
    """Environments simulated at once (results do not depend on it)."""
    clips: int | None = None
    """Screen a seeded sample of this many clips of the source (None: all)."""
    record: int = 4
    """Rollouts recorded for the viewer."""
    screen: ScreenConfig = field(default_factory=ScreenConfig)
    execution: Execution = field(default_factory=Execution, metadata={FLAT: True})
    """Where it runs: the rollout chunks and the generator (:class:`~rad2cli.backends.Execution`; its keys also flat:
    ``backend``, ``ray_address``, ``workers``, ``device``)."""

    def __post_init__(self):
        from rad2cli.models.encoders import check_sampler_name

        check_sampler_name(self.sampler)
        if self.rollouts < 2:
            raise Rad2InputError("--rollouts must be at least 2 (a reward spread needs a group)", field="rollouts")
        if self.eval_clips < 1:
            raise Rad2InputError("--eval-clips must be at least 1", field="eval_clips")


# ---------------------------------------------------------------- pure pieces


def clip_statistics(rollouts: pd.DataFrame) -> pd.DataFrame:
    """Per-clip statistics (one row per clip, in first-seen order) of a rollouts table with
    columns clip_id, scenario, reward, r_coll, r_eff, collided, min_ttc, rho."""
    g = rollouts.groupby("clip_id", sort=False)
    out = pd.DataFrame({
        "scenario": g.scenario.first(),
        "rollouts": g.size(),
        "reward_mean": g.reward.mean(), "reward_std": g.reward.std(ddof=0),
        "r_coll_mean": g.r_coll.mean(), "r_coll_std": g.r_coll.std(ddof=0),
        "r_eff_mean": g.r_eff.mean(), "r_eff_std": g.r_eff.std(ddof=0),
        "collision_share": g.collided.mean(),
        "min_ttc": g.min_ttc.min(),
        "rho_mean": g.rho.mean(),
    })
    return out.reset_index()


def clip_categories(scenario: pd.Series, expert_min_ttc: pd.Series, cfg: ScreenConfig) -> np.ndarray:
    """Each clip's objective by category: its scenario family's (the synthetic source's
    families each stress one); for a clip of no family, safety when the logged expert's
    minimum TTC (log replay) is under ``category_ttc_s``, else efficiency."""
    from rad2cli.data.objectives import scenario_objective

    fam = np.array([scenario_objective(str(x)) for x in scenario], dtype=object)
    by_ttc = np.where(np.asarray(expert_min_ttc, np.float64) < cfg.category_ttc_s, "safety", "efficiency")
    return np.where(fam == "other", by_ttc, fam).astype(str)


def screen(stats: pd.DataFrame, cfg: ScreenConfig = ScreenConfig()) -> pd.DataFrame:
    """The screening rule (module docstring) on per-clip statistics (with a ``category``
    column for ``objective="category"``): adds ``objective`` ("safety", "efficiency" or
    "") and ``drop_reason`` ("" for kept clips)."""
    s = stats.copy()
    spread = s.reward_std >= cfg.std_threshold
    risk = (s.collision_share > 0) | (s.min_ttc < cfg.ttc_margin_s)
    off_pace = (s.rho_mean < cfg.rho_min) | (s.rho_mean > cfg.rho_max)
    if cfg.objective == "outcome":
        s["objective"] = np.where(spread & risk, "safety", np.where(spread & off_pace, "efficiency", ""))
        s["drop_reason"] = np.where(~spread, "uniform", np.where(s.objective == "", "on pace", ""))
        return s
    cat = s.category.to_numpy()
    keep = spread & np.where(cat == "safety", risk, off_pace)
    s["objective"] = np.where(keep, cat, "")
    s["drop_reason"] = np.where(~spread, "uniform", np.where(keep, "", np.where(cat == "safety", "no risk", "on pace")))
    return s


def screen_statistics(rollouts: pd.DataFrame, cfg: ScreenConfig) -> pd.DataFrame:
    """:func:`clip_statistics` of the generator's rollouts; with ``objective="category"``
    also each clip's ``expert_min_ttc`` (its log-replay rollout) and ``category``."""
    if cfg.objective == "outcome":
        return clip_statistics(rollouts)
    replay = rollouts[rollouts.planner == "log_replay"]
    stats = clip_statistics(rollouts[rollouts.planner != "log_replay"])
    ttc = replay.groupby("clip_id").min_ttc.min()
    stats["expert_min_ttc"] = stats.clip_id.map(ttc).to_numpy(np.float64)
    stats["category"] = clip_categories(stats.scenario, stats.expert_min_ttc, cfg)
    return stats


def split(screened: pd.DataFrame, eval_clips: int, seed: int) -> pd.DataFrame:
    """Adds ``split`` ("train"/"eval", "" for dropped clips): per objective, a seeded
    permutation by clip; ``min(eval_clips, n // 2)`` clips go to eval (never all)."""
    s = screened.copy()
    s["split"] = ""
    for k, obj in enumerate(OBJECTIVES):
        rows = np.flatnonzero((s.objective == obj).to_numpy())
        if len(rows) == 0:
            continue
        ids = s.clip_id.to_numpy()[rows]
        order = rows[np.argsort(ids)]  # independent of the table's row order
        perm = np.random.default_rng([seed, 17, k]).permutation(len(order))
        n_eval = min(eval_clips, len(order) // 2) if len(order) > 1 else 0
        s.loc[s.index[order[perm[:n_eval]]], "split"] = "eval"
        s.loc[s.index[order[perm[n_eval:]]], "split"] = "train"
    return s


def subsets_of(table: pd.DataFrame) -> dict[str, list[str]]:
    """The four subsets (clip ids sorted) of a screened and split table."""
    out = {}
    for obj in OBJECTIVES:
        for sp in SPLITS:
            out[f"{obj}/{sp}"] = sorted(table.clip_id[(table.objective == obj) & (table.split == sp)])
    return out


def report(table: pd.DataFrame) -> pd.DataFrame:
    """Counts and reward statistics: all screened clips, dropped by reason, and each subset."""
    rows = [{"set": "screened", "clips": len(table)}]
    # "no risk" exists only under objective="category": the outcome rule's report keeps its rows
    reasons = [r for r in DROP_REASONS if r != "no risk" or "category" in table.columns]
    for r in reasons:
        rows.append({"set": f"dropped: {r}", "clips": int((table.drop_reason == r).sum())})
    kept = table[table.drop_reason == ""]
    rows.append({"set": "kept", "clips": len(kept)})
    for obj in OBJECTIVES:
        for sp in SPLITS:
            rows.append({"set": f"{obj}/{sp}", "clips": int(((table.objective == obj) & (table.split == sp)).sum())})
    out = pd.DataFrame(rows)
    sel = {"screened": table, "kept": kept}
    sel.update({f"dropped: {r}": table[table.drop_reason == r] for r in reasons})
    sel.update({f"{o}/{s}": table[(table.objective == o) & (table.split == s)] for o in OBJECTIVES for s in SPLITS})
    for col in ("reward_mean", "reward_std", "collision_share", "rho_mean"):
        out[col] = [float(sel[k][col].mean()) if len(sel[k]) else float("nan") for k in out.set]
    return out


def family_mix(table: pd.DataFrame) -> pd.DataFrame:
    """Scenario-family shares of the source (screened) clips and of each objective's kept clips."""
    cols = {"source": table}
    for obj in OBJECTIVES:
        cols[obj] = table[table.objective == obj]
    fams = sorted(table.scenario.unique())
    return pd.DataFrame({"scenario": fams, **{k: [float((v.scenario == f).mean()) if len(v) else 0.0 for f in fams]
                                               for k, v in cols.items()}})


# ---------------------------------------------------------------- the stage


def _plot_histogram(path: Path, stds: np.ndarray, threshold: float) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.hist(stds, bins=40, color="#4a7fb5")
    ax.axvline(threshold, color="#d62728", linestyle="--", label=f"threshold {threshold:g}")
    ax.set_xlabel("per-clip std of the rollout reward")
    ax.set_ylabel("clips")
    ax.legend()
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100)
    tmp.replace(path)


def _record(path: Path, run_id: str, stds: np.ndarray, threshold: float, traces) -> None:
    try:
        import rerun as rr

        from rad2cli.viz.recording import Recorder
        from rad2cli.viz.scene import log_rollout
    except ImportError:
        return
    counts, edges = np.histogram(stds, bins=40)
    with Recorder(path, run_id, "sim") as rec:
        rec.stream.log("curation/reward_std_histogram", rr.BarChart(counts.astype(np.float64)), static=True)
        rec.stream.log("curation/threshold", rr.TextDocument(
            f"reward std threshold {threshold:g}; bins from {edges[0]:.3f} to {edges[-1]:.3f} "
            f"in steps of {edges[1] - edges[0]:.4f}"), static=True)
        for tr in traces:
            log_rollout(rec, tr)


def curate(dataset: str, generator_run: str, cfg: CurateConfig = CurateConfig(), *, name: str | None = None,
           seed: int = 0, on_event: Events | None = None, argv=None):
    """Screen ``dataset`` with the generator of ``generator_run``; returns (run id, curated
    dataset, per-clip table, report table). ``on_event`` (rad2cli.events): "stage" curate:
    rollouts (the clips screened), then an "advance" per chunk of clips rolled out."""
    from rad2cli.data.store import open_dataset, write_dataset
    from rad2cli.engine.checkpoints import run_checkpoint
    from rad2cli.models.checkpoint import load_generator
    from rad2cli.models.planner import GeneratorPlanner
    from rad2cli.paths import check_name
    from rad2cli.sim.env import EnvConfig
    from rad2cli.sim.planners import make_planner
    from rad2cli.sim.results import write_tables
    from rad2cli.engine.closed_loop import PlannerSpec, closed_loop, closed_loop_inputs
    from rad2cli.engine.clips import select_clips
    from rad2cli.tracking.runs import find_run, start_run
    from rad2cli.models.device import resolve_device

    device = resolve_device(cfg.execution.device)
    info = find_run(generator_run)
    ckpt = run_checkpoint(info)
    gen = load_generator(ckpt, device)
    gen.check_sampling_args(cfg.candidates, cfg.sample_steps, cfg.sampler)
    ds = open_dataset(dataset)
    name = name or f"{ds.name}-curated"
    check_name(name, "dataset")
    env_cfg = EnvConfig(h_reuse=cfg.h_reuse, agents=cfg.agents, plan=gen.plan_cfg, obs=gen.obs_cfg, bev=gen.bev_cfg)
    ids = select_clips(ds, cfg.clips, seed)
    by_category = cfg.screen.objective == "category"
    config = {"dataset": ds.ref, "generator_run": info["id"], "checkpoint": str(ckpt), "name": name, **asdict(cfg)}
    backend = cfg.execution.make_backend()
    with backend, start_run("curate", config=config, seed=seed, parents={"datasets": [ds.version_ref], "runs": [info["id"]]},
                            argv=argv) as run:
        from rad2cli.config_files import write_toml

        write_toml(run.path / "config.toml", cfg, run={"dataset": ds.ref, "generator": info["id"], "name": name,
                                                       "seed": seed})
        clips = ds.clips(ids)
        work = closed_loop_inputs(
            backend, ds, ids, clips,
            local=[(GeneratorPlanner(gen, cfg.candidates, cfg.sample_steps, seed=seed, sampler=cfg.sampler), "uniform",
                    True)] + ([(make_planner("log_replay"), "argmax", False)] if by_category else []),
            remote=[PlannerSpec("generator", "uniform", True, checkpoint=str(Path(ckpt).resolve()),
                                candidates=cfg.candidates, steps=cfg.sample_steps)] + (
                [PlannerSpec("log_replay")] if by_category else []))
        # closed_loop advances by clips × planners (the log replay under --objective category too)
        emit(on_event, "stage", name="curate: rollouts", total=len(ids) * len(work["planners"]), unit="clip runs")
        rollouts, traces, _ = closed_loop(cfg=env_cfg, **work, backend=backend,
                                          seed=seed, record=cfg.record, batch=cfg.batch, rollouts=cfg.rollouts,
                                          on_event=on_event)
        table = split(screen(screen_statistics(rollouts, cfg.screen), cfg.screen), cfg.eval_clips, seed)
        subsets = subsets_of(table)
        kept_ids = [c for c in ids if c in set(table.clip_id[table.drop_reason == ""])]
        rep = report(table)
        mix = family_mix(table)
        results = run.path / "results"
        write_tables(results, {"curation": rep, "clips": table, "family_mix": mix})
        _plot_histogram(run.path / "reward_std.png", table.reward_std.to_numpy(), cfg.screen.std_threshold)
        _record(run.path / "recording.rrd", run.id, table.reward_std.to_numpy(), cfg.screen.std_threshold, traces)
        if not kept_ids:
            raise Rad2InputError(f"the screening keeps no clip of {len(table)} (reward std threshold "
                                 f"{cfg.screen.std_threshold:g}; largest std {table.reward_std.max():.3f}): lower "
                                 "--std-threshold or widen the on-pace window", field="std_threshold")
        import pyarrow as pa

        by_id = {c.clip_id: c for c in clips}
        params = {"screen": asdict(cfg.screen), "rollouts": cfg.rollouts, "h_reuse": cfg.h_reuse,
                  "candidates": cfg.candidates, "agents": cfg.agents, "eval_clips": cfg.eval_clips, "seed": seed}
        out = write_dataset(name, (by_id[c] for c in kept_ids), source="curate", params=params,
                            parents=[ds.version_ref], run_id=run.id, subsets=subsets,
                            extra={"curation": {"generator_run": info["id"], "source_dataset": ds.version_ref,
                                                **params}},
                            extra_tables={"curation": pa.Table.from_pandas(table, preserve_index=False)})
        (run.path / "subsets.json").write_text(json.dumps({k: len(v) for k, v in subsets.items()}))
        run.update(outputs={"datasets": [out.ref]})
        for r in rep.itertuples(index=False):
            run.log_metrics(0, {f"curate/{r.set}/clips": float(r.clips)})
        return run.id, out, table, rep
