"""``rad2 pretrain``: imitation-learn the diffusion generator.

Named options for the common knobs; any ``PretrainConfig`` key (``model.d_model``,
``augment.prob``) also as ``--set KEY=VALUE`` or from a ``--config FILE.toml`` (a run's
own ``config.toml`` re-runs it).
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rad2cli.cli.config_options import execution_parameters, with_parameters


def pretrain(
    dataset: Optional[str] = typer.Option(None, "--dataset", help="Dataset NAME or NAME@VERSION (not needed with --resume)."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Passes over the training samples (default 8)."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="Scenes per step (default 64)."),
    lr: Optional[float] = typer.Option(None, "--lr", help="Peak learning rate (default 1e-3)."),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="Stop after this many optimiser steps."),
    sample_every: Optional[int] = typer.Option(None, "--sample-every", help="Training samples every N steps of a clip (default 5)."),
    val_clips: Optional[int] = typer.Option(None, "--val-clips", help="Held-out clips (default 15 % of the dataset)."),
    model: List[str] = typer.Option([], "--model", help="Model size/diffusion setting KEY=VALUE (repeatable), e.g. d_model=192, dit_layers=6, sample_steps=5."),
    sampler: Optional[str] = typer.Option(None, "--sampler", metavar="ddim|truncated",
                                          help="What the generator is trained for: ddim (default; K=10 steps from "
                                               "noise) or truncated (K-means anchors of the expert futures, stored in "
                                               "the checkpoint; 2 steps). Same as --model sampler=..."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Random seed (default 0; a resumed run keeps its own)."),
    resume: Optional[str] = typer.Option(None, "--resume",
                                         help="Continue a pretrain run from its last checkpoint, with its settings "
                                              "(options given here override them)."),
    config: Optional[Path] = typer.Option(None, "--config", help="Settings from a TOML file (a run's config.toml)."),
    set_: List[str] = typer.Option([], "--set", help="KEY=VALUE for any PretrainConfig setting, e.g. model.d_model=192 "
                                                     "or augment.prob=0.3 (repeatable)."),
    **execution,
):
    """Imitation-learn the diffusion generator on expert driving.

    Trains G_θ on expert futures with pose-perturbation augmentation; checkpoints best and last."""
    import sys

    from rad2cli.cli.common import console
    from rad2cli.cli.progress import progress, progress_events
    from rad2cli.config_files import resolve
    from rad2cli.errors import Rad2InputError
    from rad2cli.recipes.pretrain import PretrainConfig, model_sets, pretrain as run_pretrain, resume_config

    given = {k: v for k, v in {"epochs": epochs, "batch_size": batch_size, "lr": lr, "max_steps": max_steps,
                               "sample_every": sample_every, "val_clips": val_clips,
                               "device": execution.get("device")}.items()
             if v is not None}
    sets = [*set_, *model_sets(model, sampler)]  # --model is a named option: over --set
    if resume is not None:  # the resumed run's settings, unless given here
        from rad2cli.tracking.runs import find_run

        cfg, run = resume_config(find_run(resume), given, config_file=config, sets=sets), {}
    else:
        cfg, run = resolve(PretrainConfig, config_file=config, sets=sets, flags=given)
    dataset = dataset or run.get("dataset")
    seed = seed if seed is not None else run.get("seed")
    if dataset is None and resume is None:
        raise Rad2InputError("name a dataset with --dataset (or a run with --resume, or a --config with a [run] "
                             "table)", field="dataset")
    for name in ("epochs", "batch_size", "max_steps", "sample_every"):
        if getattr(cfg, name) is not None and getattr(cfg, name) < 1:
            raise Rad2InputError(f"--{name.replace('_', '-')} must be at least 1", field=name)
    with progress("pretrain", transient=False) as prog:
        on_event = progress_events(
            prog, "pretrain", "step", "step", lambda e: f"loss {e['loss']:.3f}",
            epoch=lambda e: prog.print(f"epoch {e['epoch']}: val ADE {e['val/ade']:.3f} m, FDE {e['val/fde']:.3f} m, "
                                       + ", ".join(f"{k[4:]} {v:.3f}" for k, v in e.items() if k.startswith("val/min"))))
        run_id = run_pretrain(dataset, cfg, seed=seed, resume=resume, on_event=on_event, argv=sys.argv)
    console().print(f"pretrain run [bold]{run_id}[/] (checkpoints in runs/{run_id}/checkpoints)")


with_parameters(pretrain, execution_parameters(only=("device",),
                                               notes={"device": "A resumed run keeps its own unless given."}))


def register(root: typer.Typer) -> None:
    root.command("pretrain")(pretrain)
