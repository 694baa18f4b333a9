"""``rad2 curate``: reward-variance screening into safety / efficiency × train / eval."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rad2cli.cli.config_options import execution_parameters, with_parameters
from rad2cli.sim import defaults


def curate_cmd(
    dataset: Optional[str] = typer.Option(None, "--dataset", help="Source dataset NAME[@VERSION]."),
    generator: Optional[str] = typer.Option(None, "--generator", help="Pretrain run whose generator drives the rollouts."),
    rollouts: Optional[int] = typer.Option(None, "--rollouts", help="Rollouts per clip (the screened group; default 8)."),
    h_reuse: Optional[int] = typer.Option(None, "--h-reuse", help=f"Latched execution steps (default {defaults.H_REUSE})."),
    candidates: Optional[int] = typer.Option(None, "--candidates", "-M",
                                             help="Candidates per decision (one drawn at random; default 32)."),
    steps: Optional[int] = typer.Option(None, "--steps", "-K", help="Denoising steps (default the sampler's: 10 ddim, 2 truncated)."),
    sampler: Optional[str] = typer.Option(None, "--sampler", metavar="ddim|truncated",
                                          help="Sampler (default: the one the generator was pretrained for)."),
    agents: Optional[str] = typer.Option(None, "--agents", help=f"Other road users: log or idm (default {defaults.AGENTS})."),
    std_threshold: Optional[float] = typer.Option(None, "--std-threshold",
                                                  help="Drop clips whose reward std is under this (default 0.05)."),
    ttc_margin: Optional[float] = typer.Option(None, "--ttc-margin",
                                               help="Safety: a rollout collides or gets under this TTC (s; default 1.0)."),
    rho_min: Optional[float] = typer.Option(None, "--rho-min", help="Efficiency: mean progress ratio under this (lagging; default 0.95)."),
    rho_max: Optional[float] = typer.Option(None, "--rho-max", help="Efficiency: mean progress ratio over this (rushing; default 1.10)."),
    objective: Optional[str] = typer.Option(None, "--objective",
                                            help="How a clip's objective is decided: category (the default and the paper's "
                                                 "order: its scenario family or, for real logs, the logged expert's min TTC; "
                                                 "then the outcome filter) or outcome (its rollouts alone)."),
    category_ttc: Optional[float] = typer.Option(None, "--category-ttc",
                                                 help="--objective category, a clip of no family: safety under this expert "
                                                      "min TTC (s; default 3.0)."),
    eval_clips: Optional[int] = typer.Option(None, "--eval-clips", help="Eval clips per objective (default 128)."),
    clips: Optional[int] = typer.Option(None, "--clips", help="Screen a seeded sample of this many clips."),
    name: Optional[str] = typer.Option(None, "--name", help="Curated dataset name (default DATASET-curated)."),
    batch: Optional[int] = typer.Option(None, "--batch", help="Environments simulated at once (default 64; results do not depend on it)."),
    record: Optional[int] = typer.Option(None, "--record", help="Rollouts recorded for the viewer (default 4)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Run seed (default 0)."),
    config: Optional[Path] = typer.Option(None, "--config", help="Settings from a TOML file (a curate run's config.toml)."),
    set_: List[str] = typer.Option([], "--set", help="KEY=VALUE for any CurateConfig setting, e.g. screen.rho_min=0.9 "
                                                     "(repeatable)."),
    **execution,
):
    """Keep clips where the pretrained policy's outcome is uncertain.

    Rolls the generator out --rollouts times per clip with a random candidate per decision,
    drops clips whose reward std is under --std-threshold, labels the rest safety or
    efficiency and splits each into train/eval subsets (NAME@VERSION:safety/eval)."""
    import sys

    from rad2cli.backends import Execution
    from rad2cli.cli.common import console
    from rad2cli.cli.config_options import given
    from rad2cli.cli.progress import progress, progress_events
    from rad2cli.config_files import resolve
    from rad2cli.recipes.curate import CurateConfig, curate
    from rad2cli.errors import Rad2InputError
    from rad2cli.sim.results import print_table

    named = {"rollouts": rollouts, "h_reuse": h_reuse, "candidates": candidates, "sample_steps": steps,
             "sampler": sampler, "agents": agents, "eval_clips": eval_clips, "batch": batch, "clips": clips,
             "record": record, **given(Execution, execution),
             "screen.std_threshold": std_threshold, "screen.ttc_margin_s": ttc_margin, "screen.rho_min": rho_min,
             "screen.rho_max": rho_max, "screen.objective": objective, "screen.category_ttc_s": category_ttc}
    cfg, run = resolve(CurateConfig, config_file=config, sets=set_, flags={k: v for k, v in named.items() if v is not None})
    dataset, generator = dataset or run.get("dataset"), generator or run.get("generator")
    name = name or run.get("name")
    seed = seed if seed is not None else int(run.get("seed", 0))
    if dataset is None or generator is None:
        raise Rad2InputError("give --dataset and --generator (or a --config with a [run] table)",
                             field="dataset" if dataset is None else "generator")
    with progress("curate: rollouts") as prog:
        run_id, ds, table, rep = curate(dataset, generator, cfg, name=name, seed=seed, argv=sys.argv,
                                        on_event=progress_events(prog))
    con = console()
    print_table(rep, title=f"curation — run {run_id} → dataset {ds.ref}", console=con)
    con.print(f"subsets: {', '.join(f'{ds.ref}:{k}' for k in ds.subsets)}")


with_parameters(curate_cmd, execution_parameters())


def register(root: typer.Typer) -> None:
    root.command("curate")(curate_cmd)
