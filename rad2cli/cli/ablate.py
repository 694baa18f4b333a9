"""``rad2 ablate``: a grid of settings → child runs → a paper-style table and curves."""

from __future__ import annotations

from typing import List, Optional

import typer

from rad2cli.cli.config_options import execution_parameters, with_parameters


def ablate_cmd(
    base: Optional[str] = typer.Option(None, "--base", help="Run every cell starts from (a pretrain run)."),
    grid: List[str] = typer.Option([], "--grid", metavar="KEY=V1,V2",
                                   help="A varied setting (repeatable; cells are the product), e.g. candidates=8,32 or "
                                        "h_reuse=4,8. Keys: EvalConfig fields; rl.* keys need rad2 rl."),
    preset: Optional[str] = typer.Option(None, "--preset",
                                         help="A named grid: M (inference scaling, M = 8..128); pipeline, h_reuse, "
                                              "filter, disc_init, group_size, entropy (need rad2 rl)."),
    set_: List[str] = typer.Option([], "--set", metavar="KEY=VALUE",
                                   help="Fixed setting for every cell (repeatable): an EvalConfig key, or rl.KEY for "
                                        "the RL config of rl cells (e.g. rl.clips_per_batch=8)."),
    dataset: Optional[str] = typer.Option(None, "--dataset", help="Evaluation dataset, e.g. a curated NAME:eval (default: the base run's)."),
    clips: Optional[int] = typer.Option(None, "--clips", help="Evaluate a seeded sample of this many clips."),
    seeds: int = typer.Option(1, "--seeds", help="Seeds per cell (mean ± std over them)."),
    budget: Optional[int] = typer.Option(None, "--budget", help="Per-cell training budget (rl cells; unused by eval cells)."),
    clips_group: str = typer.Option("all", "--clips-group", help="Clip group reported: all, safety, efficiency, other."),
    planner: Optional[str] = typer.Option(None, "--planner", help="Planner row reported (default: the evaluated policy)."),
    resume: Optional[str] = typer.Option(None, "--resume", help="Finish an earlier ablation: rerun only its missing or failed cells."),
    fresh: bool = typer.Option(False, "--fresh", help="Run every cell again instead of reusing finished ones."),
    seed: int = typer.Option(0, "--seed", help="First seed."),
    **execution,
):
    """Ablate settings over child runs; tabulate and plot the metrics.

    Each cell × seed is an ordinary eval run naming the ablation as parent; finished cells
    are reused. With --backend ray each cell × seed is a Ray task. Table on screen, in results/ablation.md and .parquet; plots/ and a recording."""
    import sys

    from rad2cli.ablate.grid import RL_PREFIX, AblateConfig, eval_config_cls, parse_grids
    from rad2cli.ablate.run import ablate, check_cell_backend, resume_config
    from rad2cli.ablate.summary import print_summary
    from rad2cli.backends import Execution
    from rad2cli.cli.config_options import given
    from rad2cli.cli.common import console
    from rad2cli.cli.progress import progress, progress_events
    from rad2cli.errors import Rad2InputError
    from rad2cli.overrides import apply_overrides

    rl_set = tuple(a.strip()[len(RL_PREFIX):] for a in set_ if a.strip().startswith(RL_PREFIX))
    set_ = [a for a in set_ if not a.strip().startswith(RL_PREFIX)]
    ex = Execution(**given(Execution, execution))
    check_cell_backend(ex.backend, ex.ray_address, ex.workers, tuple(set_))
    if resume is not None:
        if base or grid or preset:
            raise Rad2InputError("--resume takes the base and grid of the earlier ablation; drop --base/--grid/--preset",
                                 field="resume")
        cfg = resume_config(resume)
    else:
        if base is None:
            raise Rad2InputError("name the run to ablate with --base RUN", field="base")
        apply_overrides(eval_config_cls()(), set_, option="--set")  # checked before any run starts
        cfg = AblateConfig(base=base, grid=parse_grids(grid, preset), dataset=dataset, clips=clips, seeds=seeds,
                           seed=seed, budget=budget, clips_group=clips_group, planner=planner, eval_set=tuple(set_),
                           rl_set=rl_set)
    with progress("ablating") as prog:
        # rl cells report their batches on the same line as the cell (eval cells their stages)
        on_event = progress_events(prog, "rl batches", "batch", "batch")
        run_id, summary, results = ablate(cfg, resume=resume, fresh=fresh, on_event=on_event, argv=sys.argv,
                                          backend=ex.backend, ray_address=ex.ray_address, workers=ex.workers)
    con = console()
    print_summary(summary, cfg.keys, title=f"ablation {run_id} (clips {cfg.clips_group})", console=con)
    reused = int(results["reused"].sum())
    con.print(f"ablation run [bold]{run_id}[/]: {len(results)} cell runs ({reused} reused); "
              f"table in runs/{run_id}/results/ablation.md, curves: rad2 view {run_id}")
    failed = int((results["status"] != "finished").sum())
    if failed:
        console(stderr=True).print(f"{failed} cell run(s) failed; rerun with: rad2 ablate --resume {run_id}")
        raise typer.Exit(1)


CELLS = {"backend": "Here: where the cells run (local: one after the other; ray: one task per cell × seed).",
         "ray_address": "RAD2_HOME must be shared by its nodes.", "workers": "At most one per cell run."}
"""What the execution options mean for ``rad2 ablate`` (a cell's own rollouts: ``--set backend=...``)."""

with_parameters(ablate_cmd, execution_parameters(skip=("device",), notes=CELLS))


def register(root: typer.Typer) -> None:
    root.command("ablate")(ablate_cmd)
