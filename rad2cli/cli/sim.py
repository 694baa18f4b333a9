"""``rad2 sim run``: closed-loop baselines in BEV-Warp."""

from __future__ import annotations

from typing import List, Optional

import typer

from rad2cli.cli.config_options import execution_parameters, with_parameters
from rad2cli.sim import defaults

app = typer.Typer(help="Drive a dataset's clips closed-loop with baseline planners.", no_args_is_help=True)


def run(
    dataset: str = typer.Option(..., "--dataset", help="Dataset NAME or NAME@VERSION."),
    planner: List[str] = typer.Option(["pdm"], "--planner", help="log_replay, constant_velocity or pdm (repeatable)."),
    clips: Optional[int] = typer.Option(None, "--clips", help="Simulate a seeded sample of this many clips (default all)."),
    scenario: Optional[str] = typer.Option(None, "--scenario", help="Only clips of this scenario family."),
    h_reuse: int = typer.Option(defaults.H_REUSE, "--h-reuse", help="Steps a chosen trajectory is executed before replanning."),
    agents: str = typer.Option(defaults.AGENTS, "--agents", help="Other road users: log (replay) or idm (reactive vehicles)."),
    replan_ttc: Optional[float] = typer.Option(None, "--replan-ttc", metavar="SECONDS",
                                               help="Replan early when the committed plan's TTC falls under this (off by default)."),
    seed: int = typer.Option(0, "--seed"),
    record: int = typer.Option(8, "--record", help="Rollouts recorded for the viewer (0: none)."),
    batch: int = typer.Option(64, "--batch", help="Environments simulated at once."),
    **execution,
):
    """Drive the dataset's clips with baseline planners; metrics table on screen and in the run."""
    import sys

    from rad2cli.backends import Execution
    from rad2cli.cli.common import console
    from rad2cli.cli.config_options import given
    from rad2cli.recipes.simulate import SimConfig, simulate
    from rad2cli.sim.env import EnvConfig
    from rad2cli.sim.results import print_table

    cfg = SimConfig(planners=tuple(planner), clips=clips, scenario=scenario, record=record, batch=batch,
                    env=EnvConfig(h_reuse=h_reuse, agents=agents, replan_ttc_s=replan_ttc),
                    execution=Execution(**given(Execution, execution)))
    from rad2cli.cli.progress import progress, progress_events

    with progress("simulating (rollouts)") as prog:
        run_id, metrics, _ = simulate(dataset, cfg, seed=seed, argv=sys.argv, on_event=progress_events(prog))
    print_table(metrics, title=f"closed loop — run {run_id}", console=console())


app.command("run")(with_parameters(run, execution_parameters(skip=("device",))))  # baselines: no networks


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="sim")
