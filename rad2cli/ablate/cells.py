"""One cell × seed of an ablation: what a cell runner gets, the runners, and the result row.

A child run is an ordinary run of a *cell runner*, naming the ablation and the base run as
parents and carrying, in its config, ``ablate = {"key": <hash of the cell's full spec>,
"cell": "candidates=8", "seed": 0}``. The ``eval`` runner evaluates the base run with the
cell's EvalConfig; the ``rl`` runner (:func:`rad2cli.rl.cell.run_ablation_cell`) trains
from it with the cell's ``rl.*`` overrides and evaluates the result. Both return the id of
an eval run whose ``results/closed_loop.parquet`` the ablation reports.

Where cells run (``--backend local|ray``, :mod:`rad2cli.backends`): every cell × seed
still to run is one item, a :class:`CellTask` — a small plain description (runner kind,
base run id, dataset ref, the cell's override text, seed, budget, the ``RAD2_HOME``
path), never a model — mapped with :func:`run_cell_task`, which rebuilds the cell's
:class:`CellJob` and runs the same cell runner the local loop runs. Children are written
by the workers straight into ``RAD2_HOME/runs``: on one machine the workers share its
filesystem; **on a cluster ``RAD2_HOME`` must be a shared filesystem** (NFS, a mounted
bucket) that every node sees at the same path. A cell that fails, here or on a worker,
comes back as its ``failed`` row, never as an exception.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from rad2cli.ablate.compute import read_policy_compute, wants_compute, write_policy_compute
from rad2cli.ablate.grid import Cell, eval_config
from rad2cli.ablate.summary import TABLE_METRICS, select_row
from rad2cli.errors import Rad2InputError
from rad2cli.events import Events, emit
from rad2cli.rl.cell import run_ablation_cell


@dataclass(frozen=True)
class CellJob:
    """Everything a cell runner needs for one cell × seed."""

    ablation: str
    base: str
    cell: Cell
    seed: int
    dataset: str | None
    clips: int | None
    budget: int | None
    eval_cfg: object
    """The EvalConfig of this cell (fixed overrides, then the cell's)."""
    rl_set: tuple[str, ...] = ()
    """Fixed RL config overrides applied before ``cell.rl`` (:attr:`AblateConfig.rl_set`)."""
    tag: dict = field(default_factory=dict)
    """Put in the child's config under ``ablate`` (key, cell, seed) so it can be found again."""
    argv: tuple[str, ...] | None = None
    on_event: Events | None = None
    """Passed to the cell's stages (rad2cli.events)."""


def run_eval_cell(job: CellJob) -> str:
    """Evaluate the base run with the cell's EvalConfig; returns the eval run id."""
    from rad2cli.recipes.evaluate import evaluate

    run_id, _, _ = evaluate(job.base, job.dataset, clips=job.clips, cfg=job.eval_cfg, seed=job.seed,
                            on_event=job.on_event, argv=list(job.argv) if job.argv is not None else None,
                            parent_runs=(job.ablation,), extra_config={"ablate": job.tag})
    return run_id


RUNNERS: dict[str, Callable[[CellJob], str]] = {"eval": run_eval_cell, "rl": run_ablation_cell}
"""Cell runner per kind (:attr:`AblateConfig.runner`), looked up when a cell runs, so a test can
substitute one (``monkeypatch.setitem(RUNNERS, "eval", fake)``). A runner takes a
:class:`CellJob`, passes ``job.tag`` as the ``ablate`` entry of its eval run's config, names
``job.ablation`` as a parent, and returns that eval run's id."""
CHILD_COMMAND = "eval"
"""The command of the child run a runner's id points to (both runners end in an eval run)."""


def closed_loop_path(info: dict) -> Path:
    """The closed-loop table of a child run (``info``: its run.json)."""
    return Path(info["path"]) / "results" / "closed_loop.parquet"


def failed_row(error: BaseException) -> dict:
    """The result row of a cell × seed that produced no run: its error's first line."""
    text = f"{type(error).__name__}: {error}".splitlines()[0][:300]
    return {"run": "", "status": "failed", "reused": False, "error": text}


def result_row(info: dict, clips_group: str, planner: str | None, reused: bool) -> dict:
    """The result row of a child run: its status, and the reported metrics when it finished."""
    import pandas as pd

    row = {"run": info["id"], "status": info.get("status", "finished"), "reused": reused, "error": ""}
    if row["status"] == "finished":
        try:
            m = select_row(pd.read_parquet(closed_loop_path(info)), clips_group, planner)
            row.update({k: float(m[k]) for k in TABLE_METRICS})
            row.update(read_policy_compute(info))
        except (OSError, ValueError, KeyError) as e:
            row.update(status="failed", error=f"results: {e}".splitlines()[0][:300])
    return row


def run_cell(runner: Callable[[CellJob], str], job: CellJob, clips_group: str, planner: str | None) -> dict:
    """``runner(job)``, then its reported row (:func:`result_row`); a runner that raises is a failed row."""
    from rad2cli.tracking.runs import find_run

    try:
        info = find_run(runner(job))
        if wants_compute(job.cell) and info.get("status", "finished") == "finished":
            write_policy_compute(info)
    except KeyboardInterrupt:
        raise
    except Exception as e:  # a failed cell is reported, not hidden (Rad2InputError included)
        return failed_row(e)
    return result_row(info, clips_group, planner, reused=False)


@dataclass(frozen=True)
class CellTask:
    """One cell × seed to run, as a backend item: plain text and numbers only (what a
    Ray worker receives; it reads the base run's checkpoint and the dataset itself).

    :meth:`job` turns it back into the :class:`CellJob` the local loop builds."""

    runner: str
    """Cell runner kind, a key of :data:`RUNNERS` (``eval`` or ``rl``)."""
    ablation: str
    """The ablation run's id (the children's first parent)."""
    base: str
    """The base run's full id."""
    assignments: tuple[str, ...]
    """The cell's ``key=value`` assignments (:attr:`Cell.assignments`)."""
    seed: int
    dataset: str | None
    """Evaluation dataset ref (None: the base run's)."""
    clips: int | None
    budget: int | None
    eval_set: tuple[str, ...]
    """Fixed EvalConfig overrides applied before the cell's own."""
    tag: dict
    """The children's ``config.ablate`` entry (key, cell, seed, ablation)."""
    clips_group: str
    planner: str | None
    home: str
    """Absolute ``RAD2_HOME`` of the driver (a shared filesystem on a cluster)."""
    argv: tuple[str, ...] | None = None
    position: tuple[int, int] = (0, 1)
    """(index, count) of this cell × seed in the ablation, for progress messages."""
    rl_set: tuple[str, ...] = ()
    """Fixed RL config overrides applied before the cell's own."""

    @property
    def label(self) -> str:
        return Cell(self.assignments).label

    def job(self, on_event: Events | None = None) -> CellJob:
        """The cell runner's input (its EvalConfig built here, so a bad one is this cell's failure)."""
        cell = Cell(tuple(self.assignments))
        return CellJob(ablation=self.ablation, base=self.base, cell=cell, seed=self.seed, dataset=self.dataset,
                       clips=self.clips, budget=self.budget, eval_cfg=eval_config(tuple(self.eval_set), cell),
                       tag=dict(self.tag), argv=self.argv, on_event=on_event, rl_set=tuple(self.rl_set))


def run_cell_task(task: CellTask, on_event: Events | None = None) -> dict:
    """Run one cell × seed where this function runs (the driver or a Ray worker); returns
    its per-seed result row (see :func:`run_cell`). Never raises for a failing cell.
    ``on_event``: a "status" naming the cell, then the cell's own events."""
    from rad2cli.paths import home

    emit(on_event, "status", text=f"cell {task.position[0] + 1}/{task.position[1]} {task.label} seed {task.seed}")
    if Path(task.home) != home().resolve():  # a worker started elsewhere: write where the driver reads
        os.environ["RAD2_HOME"] = task.home
    try:
        runner = RUNNERS.get(task.runner)
        if runner is None:
            raise Rad2InputError(f"no {task.runner} cell runner here", field="grid")
        job = task.job(on_event)
    except Exception as e:  # noqa: BLE001 - reported as the cell's failure, like the runner's own
        return failed_row(e)
    return run_cell(runner, job, task.clips_group, task.planner)
