"""The whole chain on the embedded default: ingest synthetic → pretrain → eval (``rad2 demo``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of the embedded default run (about 10 minutes on a 2-core laptop CPU)."""

    clips: int = 1200
    """Synthetic clips generated (training + held out)."""
    val_clips: int = 200
    """Held-out clips for validation and evaluation."""
    epochs: int = 3
    """Pretraining epochs."""
    max_steps: int | None = None
    """Cap on pretraining optimiser steps."""
    eval_clips: int | None = None
    """Evaluate on this many of the held-out clips (None: all)."""
    candidates: int = 32
    """M at evaluation."""
    name: str = "demo"
    """Dataset name."""


def run_demo(cfg: DemoConfig = DemoConfig(), seed: int = 0, on_stage=None, on_event=None):
    """Returns (dataset ref, pretrain run id, eval run id, open-loop table, closed-loop table)."""
    from rad2cli.evaluate import EvalConfig, evaluate
    from rad2cli.ingest import ingest_synthetic
    from rad2cli.pretrain import PretrainConfig, pretrain

    if on_stage:
        on_stage(f"ingest: {cfg.clips} synthetic clips")
    ds, _ = ingest_synthetic(cfg.name, cfg.clips, seed, workers=2)
    if on_stage:
        on_stage(f"pretrain on {ds.ref}")
    pcfg = PretrainConfig(epochs=cfg.epochs, max_steps=cfg.max_steps, val_clips=cfg.val_clips)
    prun = pretrain(ds.ref, pcfg, seed=seed, on_event=on_event)
    if on_stage:
        on_stage(f"eval of {prun}")
    erun, ol, cl = evaluate(prun, ds.ref, clips=cfg.eval_clips, cfg=EvalConfig(candidates=cfg.candidates), seed=seed,
                            on_status=on_stage)
    return ds.ref, prun, erun, ol, cl
