"""The whole chain on the embedded default (``rad2 demo``): ingest synthetic → pretrain →
eval → curate → rl → a small ablation: inference-time M of the RL run, and one trained
preset (the discriminator's initialisation) at a budget of a few batches per cell."""

from __future__ import annotations

from dataclasses import dataclass, field

from rad2cli.events import Events, emit


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of the embedded default run (README: measured time and memory), chosen to fit
    30 minutes on a 2-core laptop: a demonstration of every stage, not the RL benchmark
    (README, "Joint RL", has the full-size recipe)."""

    clips: int = 320
    """Synthetic clips generated (training + held out)."""
    val_clips: int = 64
    """Held-out clips for validation and evaluation of pretraining."""
    epochs: int = 2
    """Pretraining epochs."""
    max_steps: int | None = None
    """Cap on pretraining optimiser steps."""
    eval_clips: int | None = 48
    """Evaluate pretraining on this many of the held-out clips (None: all)."""
    candidates: int = 32
    """M at evaluation and in RL."""
    name: str = "demo"
    """Dataset name."""
    curate_rollouts: int = 4
    """Rollouts per clip in curation."""
    curate_candidates: int = 1
    """M in curation. Curation executes one candidate drawn uniformly at random, and one of M
    i.i.d. draws picked at random is distributed as one draw: M = 1 screens the same policy
    at a fraction of the generator's work."""
    curate_eval_clips: int = 32
    """Eval clips per objective."""
    rl_eval_clips: int | None = None
    """RL evaluation clips per objective (None: the whole eval subsets)."""
    rl_batches: int = 8
    """RL batches (one generator update, after the 8th: a full buffer turnover)."""
    rl_clips_per_batch: int = 8
    """Clips per RL batch (× G = 4 rollouts each)."""
    rl_val_clips: int = 12
    """Validation clips per objective held out from the train subsets (best checkpoint)."""
    rl_scorer_clips: int = 32
    """Train clips rolled out for the supervised-scorer baseline (RLConfig.scorer_clips)."""
    rl_scorer_steps: int = 100
    """Its optimiser steps (RLConfig.scorer_steps)."""
    ablate_M: tuple[int, ...] = (8, 32)
    """Inference-time scaling: the RL run evaluated at these M (empty: no ablation)."""
    ablate_preset: str | None = "disc_init"
    """A trained preset (``rad2 ablate --preset``): one RL run per cell from the pretrained
    generator, at the demo's RL sizes (None: none)."""
    ablate_budget: int = 2
    """RL batches per cell of the trained preset."""
    stages: tuple[str, ...] = field(default=("ingest", "pretrain", "eval", "curate", "rl", "ablate"))
    device: str = "cpu"
    """Where every stage runs the networks (rad2cli.models.device)."""


def run_demo(cfg: DemoConfig = DemoConfig(), seed: int = 0, on_event: Events | None = None):
    """Returns a dict: dataset, pretrain, eval (run ids), open_loop / closed_loop tables,
    and when those stages ran curated (dataset ref), curate, rl, rl_headline, ablate and
    ablate_trained (run ids), ablations: [(ablation run id, summary table, its grid keys)].

    ``on_event`` (rad2cli.events): a "stage" as each step of the chain starts, and the
    events of the step (passed on to ingest, pretrain, eval, curate, rl and ablate)."""
    from rad2cli.backends import Execution
    from rad2cli.models.device import resolve_device
    from rad2cli.recipes.evaluate import EvalConfig, evaluate
    from rad2cli.recipes.ingest import ingest_synthetic
    from rad2cli.recipes.pretrain import PretrainConfig, pretrain

    def stage(name: str) -> None:
        emit(on_event, "stage", name=name, total=None, unit="")

    resolve_device(cfg.device)  # a missing GPU is said before the chain starts
    dev = cfg.device
    ex = Execution(device=dev)
    on_dev = () if dev == "cpu" else (f"device={dev}",)  # ablation overrides (none on the CPU: same cell keys)
    out = {}
    stage(f"ingest: {cfg.clips} synthetic clips")
    ds, _ = ingest_synthetic(cfg.name, cfg.clips, seed, workers=2, on_event=on_event)
    out["dataset"] = ds.ref
    stage(f"pretrain on {ds.ref}")
    pcfg = PretrainConfig(epochs=cfg.epochs, max_steps=cfg.max_steps, val_clips=cfg.val_clips, device=dev)
    prun = pretrain(ds.ref, pcfg, seed=seed, on_event=on_event)
    out["pretrain"] = prun
    stage(f"eval of {prun}")
    erun, ol, cl = evaluate(prun, ds.ref, clips=cfg.eval_clips, cfg=EvalConfig(candidates=cfg.candidates, execution=ex),
                            seed=seed, on_event=on_event)
    out.update(eval=erun, open_loop=ol, closed_loop=cl)
    if "curate" not in cfg.stages:
        return out
    from rad2cli.recipes.curate import CurateConfig, curate

    stage(f"curate {ds.ref} with {prun}")
    crun, cds, _, rep = curate(ds.ref, prun, CurateConfig(rollouts=cfg.curate_rollouts, candidates=cfg.curate_candidates,
                                                          eval_clips=cfg.curate_eval_clips, execution=ex),
                                seed=seed, on_event=on_event)
    out.update(curate=crun, curated=cds.ref, curation=rep)
    if "rl" not in cfg.stages:
        return out
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import train_rl

    stage(f"rl on {cds.ref}")
    rl_cfg = RLConfig(batches=cfg.rl_batches, candidates=cfg.candidates, clips_per_batch=cfg.rl_clips_per_batch,
                      eval_every=cfg.rl_batches, eval_clips=cfg.rl_eval_clips, val_clips=cfg.rl_val_clips,
                      scorer_clips=cfg.rl_scorer_clips, scorer_steps=cfg.rl_scorer_steps, execution=ex)
    rrun, _, head = train_rl(cds.version_ref, prun, rl_cfg, seed=seed, on_event=on_event)
    out.update(rl=rrun, rl_headline=head)
    if "ablate" not in cfg.stages:
        return out
    from rad2cli.ablate import PRESETS, AblateConfig, ablate

    evals = ("baselines=", "record=0", *on_dev)
    if cfg.ablate_M:
        stage(f"ablate: {rrun} at M = {', '.join(map(str, cfg.ablate_M))}")
        arun, table, _ = ablate(AblateConfig(base=rrun, grid=(("candidates", tuple(map(str, cfg.ablate_M))),),
                                             dataset=f"{cds.version_ref}:eval", seed=seed, eval_set=evals),
                                on_event=on_event)
        out.update(ablate=arun)
        out.setdefault("ablations", []).append((arun, table, ("candidates",)))
    if cfg.ablate_preset:
        stage(f"ablate: preset {cfg.ablate_preset}, {cfg.ablate_budget} RL batches per cell from {prun}")
        # the cells train at the demo's RL sizes and report the ablation's own evaluation on all
        # eval clips; the RL runs' internal evaluation (their curves) is kept small
        rl_set = (*(f"{k}={getattr(rl_cfg, k)}" for k in ("candidates", "clips_per_batch", "val_clips")),
                  f"eval_every={cfg.ablate_budget}", "eval_clips=8", *on_dev)
        grid = PRESETS[cfg.ablate_preset]
        trun, ttable, _ = ablate(AblateConfig(base=prun, grid=grid, dataset=f"{cds.version_ref}:eval", seed=seed,
                                              budget=cfg.ablate_budget, eval_set=(f"candidates={cfg.candidates}", *evals),
                                              rl_set=rl_set), on_event=on_event)
        out.update(ablate_trained=trun)
        out.setdefault("ablations", []).append((trun, ttable, tuple(k for k, _ in grid)))
    return out
