"""``rad2 eval``: open- and closed-loop metrics of a trained planner on any datasets, with baselines."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rad2cli.cli.config_options import execution_parameters, with_parameters
from rad2cli.sim import defaults


def eval_cmd(
    run: str = typer.Argument(..., help="A pretrain or rl run id (or unique prefix)."),
    dataset: Optional[List[str]] = typer.Option(
        None, "--dataset", metavar="NAME[@VER][:SUBSET]",
        help="Dataset to evaluate on, repeatable: a row per dataset and an overall row (default: the run's; "
             "its held-out clips)."),
    checkpoint: Optional[str] = typer.Option(None, "--checkpoint", metavar="best|last",
                                             help="Which saved checkpoint (default: best where saved, else last)."),
    clips: Optional[int] = typer.Option(None, "--clips", help="Evaluate a seeded sample of this many clips per dataset."),
    config: Optional[Path] = typer.Option(None, "--config", help="Settings from a TOML file (an eval run's config.toml)."),
    set_: List[str] = typer.Option([], "--set", help="KEY=VALUE for any EvalConfig setting (repeatable)."),
    candidates: Optional[int] = typer.Option(None, "--candidates", "-M", help="Candidates per decision (M; default 32)."),
    steps: Optional[int] = typer.Option(None, "--steps", "-K", help="Denoising steps (K; default the sampler's: 10 ddim, 2 truncated)."),
    sampler: Optional[str] = typer.Option(None, "--sampler", metavar="ddim|truncated",
                                          help="Sampler (default: the one the generator was pretrained for)."),
    h_reuse: Optional[int] = typer.Option(None, "--h-reuse", help=f"Latched execution steps (default {defaults.H_REUSE})."),
    agents: Optional[str] = typer.Option(None, "--agents", help="Other road users: log (replay, the default) or idm (reactive vehicles)."),
    replan_ttc: Optional[float] = typer.Option(None, "--replan-ttc", metavar="SECONDS",
                                               help="Replan early when the committed plan's TTC falls under this (off by default)."),
    batch: Optional[int] = typer.Option(None, "--batch", help="Environments simulated at once (default 64; results do not depend on it)."),
    baseline: List[str] = typer.Option([], "--baseline", help="Baseline planners (repeatable; default log_replay, constant_velocity, pdm)."),
    record: Optional[int] = typer.Option(None, "--record", help="Generator rollouts recorded for the viewer (default 8)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Run seed (default 0)."),
    **execution,
):
    """Score a planner closed- and open-loop on any datasets.

    A pretrain run plays G with a random candidate; an rl run G + its trained D (argmax).

    Tables on screen and in the eval run (Parquet + Markdown)."""
    import sys

    from rad2cli.cli.common import console
    from rad2cli.recipes.evaluate import EvalConfig, evaluate
    from rad2cli.sim.results import print_table

    from rad2cli.backends import Execution
    from rad2cli.cli.config_options import given, resolve

    named = {"candidates": candidates, "sample_steps": steps, "sampler": sampler, "h_reuse": h_reuse, "agents": agents,
             "replan_ttc_s": replan_ttc, "baselines": tuple(baseline) or None, "record": record, "batch": batch,
             **given(Execution, execution)}
    cfg, run_table = resolve(EvalConfig, config_file=config, sets=set_,
                             flags={k: v for k, v in named.items() if v is not None})
    dataset = dataset or run_table.get("dataset") or None
    clips = clips if clips is not None else run_table.get("clips")
    checkpoint = checkpoint or run_table.get("checkpoint")
    seed = seed if seed is not None else int(run_table.get("seed", 0))
    from rad2cli.cli.progress import progress, progress_events

    with progress("evaluating") as prog:
        run_id, ol, cl = evaluate(run, dataset or None, clips=clips, cfg=cfg, seed=seed, checkpoint=checkpoint, argv=sys.argv,
                                  on_event=progress_events(prog))
    con = console()
    print_table(ol, title=f"open loop — eval run {run_id}", console=con)
    print_table(cl, title=f"closed loop — eval run {run_id}", console=con)


with_parameters(eval_cmd, execution_parameters())


def register(root: typer.Typer) -> None:
    root.command("eval")(eval_cmd)
