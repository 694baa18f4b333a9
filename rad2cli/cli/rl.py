"""``rad2 rl``: joint TC-GRPO (discriminator) + OGO (generator) in BEV-Warp.

Thin: every ``RLConfig`` field is an option generated from the config
(:mod:`rad2cli.cli.config_options`), also settable as ``--set KEY=VALUE`` or from a
``--config FILE.toml`` (a run's own ``config.toml`` re-runs it).
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rad2cli.cli.config_options import config_parameters, with_parameters
from rad2cli.rl.config import RLConfig

ALIASES = {"candidates": ("-M",), "sample_steps": ("--steps", "-K"), "gamma_safe_s": ("--gamma-safe",),
           "extend_ttc_s": ("--extend-ttc",)}
"""Option names kept from earlier versions beside the generated ``--field-name``."""


def rl_cmd(
    dataset: Optional[str] = typer.Option(None, "--dataset", help="Curated dataset NAME\\[@VERSION] (rad2 curate)."),
    generator: Optional[str] = typer.Option(None, "--generator", help="Pretrain run whose generator RL starts from."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Run seed (default 0; a resumed run keeps its own)."),
    resume: Optional[str] = typer.Option(None, "--resume", help="Continue an rl run from its last state, with its "
                                                                "settings unless given here."),
    config: Optional[Path] = typer.Option(None, "--config", help="Settings from a TOML file (a run's config.toml)."),
    set_: List[str] = typer.Option([], "--set", help="KEY=VALUE for any setting below (repeatable)."),
    **settings,
):
    """Train the planner in closed loop: TC-GRPO for D, OGO for G.

    Prints the paper's Tab. 1 layout (safety metrics on safety/eval, efficiency on
    efficiency/eval) for RAD-2 against IL, an untrained and a supervised scorer, and PDM."""
    import sys

    from rad2cli.cli.common import console
    from rad2cli.cli.config_options import given, resolve
    from rad2cli.cli.progress import progress, progress_events
    from rad2cli.errors import Rad2InputError
    from rad2cli.rl.train import train_rl
    from rad2cli.sim.results import print_table

    base = None
    if resume is not None:  # the resumed run's settings, except those given on this command line
        from rad2cli.tracking.runs import find_run

        base = find_run(resume).get("config") or {}
    flags = given(RLConfig, settings)
    if "minutes" in flags and "batches" not in flags and not any(s.split("=")[0].strip() == "batches" for s in set_):
        flags["batches"] = None  # --minutes alone is the budget
    cfg, run = resolve(RLConfig, base=base, config_file=config, sets=set_, flags=flags)
    dataset = dataset or (None if resume else run.get("dataset"))
    generator = generator or (None if resume else run.get("generator"))
    seed = seed if seed is not None else int(run.get("seed", 0))
    if resume is None and (dataset is None or generator is None):
        raise Rad2InputError("give --dataset and --generator (or --resume RUN, or a --config with a [run] table)",
                             field="dataset")
    with progress("rl") as prog:
        on_event = progress_events(prog, "rl", "batch", "batch",
                                   lambda e: f"reward {e['rollout/reward_mean']:.2f} CR {e['rollout/collision_rate']:.2f}")
        run_id, table, head = train_rl(dataset, generator, cfg, seed=seed, resume=resume, on_event=on_event,
                                       argv=sys.argv)
    con = console()
    print_table(head, title=f"RL — run {run_id} (safety/eval | efficiency/eval)", console=con)
    con.print(f"view: rad2 view {run_id}    re-run: rad2 rl --config {Path('runs') / run_id / 'config.toml'}")


with_parameters(rl_cmd, config_parameters(RLConfig, ALIASES, panel="RL settings (RLConfig)"))


def register(root: typer.Typer) -> None:
    root.command("rl")(rl_cmd)
