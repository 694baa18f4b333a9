"""``rad2 sim run``: closed-loop baselines in BEV-Warp."""

from __future__ import annotations

from typing import List, Optional

import typer

app = typer.Typer(help="Closed-loop simulation in BEV-Warp.", no_args_is_help=True)


@app.command("run")
def run(
    dataset: str = typer.Option(..., "--dataset", help="Dataset NAME or NAME@VERSION."),
    planner: List[str] = typer.Option(["pdm"], "--planner", help="log_replay, constant_velocity or pdm (repeatable)."),
    clips: Optional[int] = typer.Option(None, "--clips", help="Simulate a seeded sample of this many clips (default all)."),
    scenario: Optional[str] = typer.Option(None, "--scenario", help="Only clips of this scenario family."),
    h_reuse: int = typer.Option(4, "--h-reuse", help="Steps a chosen trajectory is executed before replanning."),
    seed: int = typer.Option(0, "--seed"),
    record: int = typer.Option(8, "--record", help="Rollouts recorded for the viewer (0: none)."),
    batch: int = typer.Option(64, "--batch", help="Environments simulated at once."),
):
    """Drive the dataset's clips with baseline planners; metrics table on screen and in the run."""
    from rich.progress import Progress

    from rad2cli.cli.common import console
    from rad2cli.sim.results import print_table
    from rad2cli.simulate import simulate

    with Progress(console=console(stderr=True), transient=True) as prog:
        task = prog.add_task("simulating", total=None)
        run_id, metrics, _ = simulate(dataset, list(planner), clips=clips, h_reuse=h_reuse, seed=seed, record=record,
                                      batch=batch, scenario=scenario, on_progress=lambda n: prog.advance(task, n))
    print_table(metrics, title=f"closed loop — run {run_id}")


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="sim")
