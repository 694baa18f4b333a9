"""``ablate()``: check the input, reuse finished cells, run the rest on a backend, write the tables.

Cells that finished are reused: before running a cell the registry is searched for a
finished child whose ``ablate.key`` (:func:`cell_key`) matches (same base run, dataset,
clips, budget, settings and seed), so re-running an ablation, or resuming one
(``--resume``, :func:`resume_config`) after a crash, runs only the cells that are
missing, failed or were killed. Reuse is decided here, before anything is submitted, so
it is the same on both backends; a worker process that dies is retried by Ray
(``max_retries``), and if it keeps dying the cells without a result are reported
``failed`` (rerun them with ``--resume``). Ctrl-C or a crash of the driver marks the
ablation interrupted / failed as for any run (the workers are stopped; their half-done
children read as killed).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import NamedTuple

from rad2cli.ablate.cells import (CHILD_COMMAND, RUNNERS, CellTask, closed_loop_path, failed_row, result_row, run_cell_task,
                                  run_eval_cell)
from rad2cli.ablate.grid import AblateConfig, Cell, cell_eval_config
from rad2cli.ablate.summary import TABLE_METRICS, plot_curves, record_curves, shown_metrics, summarize, to_markdown
from rad2cli.errors import Rad2InputError
from rad2cli.events import Events, emit
from rad2cli.overrides import apply_overrides
from rad2cli.rl.config import RLConfig

NOT_IN_RESULT = frozenset({"batch", "record", "backend", "ray_address", "workers"})
"""EvalConfig fields that change how a cell runs, not its numbers (left out of the cell key)."""


def resume_config(ablation_id: str) -> AblateConfig:
    """The AblateConfig an earlier ablation ran with (its recorded settings as the base layer
    of :func:`rad2cli.config_files.resolve`, the one merge of a resumed run's settings)."""
    from rad2cli.config_files import resolve
    from rad2cli.tracking.runs import find_run

    info = find_run(ablation_id)
    if info.get("command") != "ablate":
        raise Rad2InputError(f"run {info['id']} is a {info.get('command')!r} run, not an ablation", field="resume")
    c = dict(info.get("config") or {})
    c.update(eval_set=c.get("eval_set") or (), rl_set=c.get("rl_set") or ())
    try:
        return resolve(AblateConfig, base=c)[0]
    except Rad2InputError as e:
        raise Rad2InputError(f"ablation {info['id']} has an unreadable config ({e.message})",
                             file=Path(info["path"]) / "run.json", field="config") from None


def cell_key(cfg: AblateConfig, base_id: str, cell: Cell, seed: int, eval_cfg) -> str:
    """Hash of everything that determines a cell's result (two equal keys: reuse the run)."""
    ev = asdict(eval_cfg)
    ev.update(ev.pop("execution", {}))  # flat, as before the settings were grouped: the same keys
    ev = {k: v for k, v in ev.items() if k not in NOT_IN_RESULT}
    if ev.get("device") == "cpu":  # the default, left out so the keys of earlier ablations still match
        ev.pop("device")
    if ev.get("sampler", "") is None:  # the generator's own sampler: as before the setting existed
        ev.pop("sampler")
    spec = {"runner": cfg.runner, "base": base_id, "dataset": cfg.dataset, "clips": cfg.clips, "budget": cfg.budget,
            "eval": ev, "rl": list(cell.rl), "seed": int(seed)}
    if cfg.rl_set:  # absent when empty, so the keys of earlier ablations still match
        spec["rl_set"] = list(cfg.rl_set)
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:16]


def finished_children(keys: set[str], command: str = CHILD_COMMAND, root: Path | None = None) -> dict[str, dict]:
    """Finished runs of ``command`` whose ``config.ablate.key`` is in ``keys`` (the newest per key)."""
    from rad2cli.tracking.runs import list_runs

    out: dict[str, dict] = {}
    for info in list_runs(root, command=command, status="finished"):
        tag = (info.get("config") or {}).get("ablate") or {}
        if isinstance(tag, dict) and tag.get("key") in keys and closed_loop_path(info).is_file():
            out[tag["key"]] = info  # list_runs is oldest first: the newest wins
    return out


def check_cell_backend(backend: str, ray_address: str | None, workers: int | None, eval_set: tuple[str, ...] = ()) -> None:
    """Refuse a bad ``--backend`` / ``--ray-address`` / ``--workers``, and cells on Ray whose
    own rollouts would also go to Ray (``--set backend=ray``: choose one)."""
    from rad2cli.backends import check_backend

    check_backend(backend, ray_address, workers)
    sets = [a.replace(" ", "").removeprefix("execution.") for a in eval_set]
    if backend == "ray" and any(a.startswith("backend=") and a != "backend=local" for a in sets):
        raise Rad2InputError("--backend ray runs whole cells on Ray workers; drop --set backend=... (a cell's "
                             "rollouts then run in its worker)", field="backend")


def write_outputs(run, cfg: AblateConfig, base_id: str, summary, results) -> None:
    """results/ablation.{md,parquet}, the per-seed table, plots/*.png, the Rerun curves, metrics."""
    from rad2cli.sim.results import write_tables

    write_tables(run.path / "results", {"ablation_runs": results})
    summary.to_parquet(run.path / "results" / "ablation.parquet", index=False, write_page_checksum=True)
    title = f"ablation {run.id}: {', '.join(cfg.keys)} on {base_id} (clips {cfg.clips_group})"
    (run.path / "results" / "ablation.md").write_text(to_markdown(summary, cfg.keys, title))
    plot_curves(summary, cfg.keys, run.path / "plots")
    record_curves(run.path / "recording.rrd", run.id, summary, cfg.keys)
    for j, r in enumerate(summary.to_dict("records")):
        run.log_metrics(j, {f"ablation/{m}": r[m] for m in shown_metrics(summary) if math.isfinite(r[m])})


class Planned(NamedTuple):
    """One cell × seed of the ablation, its EvalConfig checked and its reuse key computed."""

    cell: Cell
    eval_cfg: object
    seed: int
    key: str


def plan(cfg: AblateConfig, backend: str, ray_address: str | None, workers: int | None):
    """Refuse bad input before anything runs (unknown run, dataset, key or value; a base run
    without a generator; a bad backend); returns (the base run's info, the cells × seeds)."""
    from rad2cli.tracking.runs import find_run

    check_cell_backend(backend, ray_address, workers, cfg.eval_set)
    base = find_run(cfg.base)
    if RUNNERS[cfg.runner] is run_eval_cell:  # a substituted runner (tests) reads no checkpoint
        from rad2cli.engine.checkpoints import run_checkpoint

        run_checkpoint(base)  # a base run without a generator is bad input, not a failure of every cell
    if cfg.dataset is not None:
        from rad2cli.data.store import open_dataset

        open_dataset(cfg.dataset)
    cells = cfg.cells()
    eval_cfgs = [cell_eval_config(cfg, c) for c in cells]  # all checked before anything runs
    if cfg.rl_set:
        apply_overrides(RLConfig(), list(cfg.rl_set), option="--set rl.")
    seeds = [cfg.seed + s for s in range(cfg.seeds)]
    jobs = [Planned(c, e, s, cell_key(cfg, base["id"], c, s, e)) for c, e in zip(cells, eval_cfgs) for s in seeds]
    return base, jobs


def make_tasks(cfg: AblateConfig, ablation: str, base_id: str, jobs: list[Planned], todo: list[int],
               argv) -> list[CellTask]:
    """The backend items of the cells × seeds still to run (indices ``todo`` of ``jobs``)."""
    from rad2cli.paths import home

    root = str(home().resolve())
    return [CellTask(runner=cfg.runner, ablation=ablation, base=base_id, assignments=jobs[i].cell.assignments,
                     seed=jobs[i].seed, dataset=cfg.dataset, clips=cfg.clips, budget=cfg.budget,
                     eval_set=tuple(cfg.eval_set), rl_set=tuple(cfg.rl_set),
                     tag={"key": jobs[i].key, "cell": jobs[i].cell.label, "seed": jobs[i].seed, "ablation": ablation},
                     clips_group=cfg.clips_group, planner=cfg.planner, home=root,
                     argv=tuple(argv) if argv is not None else None, position=(i, len(jobs))) for i in todo]


def run_tasks(pool, tasks: list[CellTask], todo: list[int], count: int, on_event: Events | None) -> dict[int, dict]:
    """Map the tasks over the backend; returns the result row per job index. Cells a dead
    backend left without a result are failed rows."""
    rows: dict[int, dict] = {}

    def arrived(j: int, row: dict) -> None:
        i = todo[j]
        rows[i] = row
        what = "done" if row["status"] == "finished" else f"failed: {row['error']}"
        emit(on_event, "status", text=f"cell {i + 1}/{count} {tasks[j].label} seed {tasks[j].seed} {what}")

    if not tasks:
        return rows
    if pool.name == "local":  # the same function in this process, with its progress messages
        fn = functools.partial(run_cell_task, on_event=on_event)
    else:
        fn = run_cell_task
        emit(on_event, "status", text=f"{len(tasks)} cell runs on {pool.name} ({pool.num_workers} worker"
                                      f"{'s' if pool.num_workers != 1 else ''})")
    try:
        pool.map(fn, tasks, on_result=arrived)
    except Exception as e:  # noqa: BLE001 - e.g. a worker that kept dying: its cells are reported failed
        for i in todo:
            rows.setdefault(i, failed_row(e))
    return rows


def results_table(cfg: AblateConfig, jobs: list[Planned], rows: dict[int, dict]):
    """One row per cell × seed: the cell, its values per key, seed, key, then its result row."""
    import pandas as pd

    table = [{"cell": j.cell.label, **{k: j.cell.value(k) for k in cfg.keys}, "seed": j.seed, "key": j.key, **rows[i]}
             for i, j in enumerate(jobs)]
    results = pd.DataFrame(table)
    for m in TABLE_METRICS:
        if m not in results.columns:
            results[m] = float("nan")
    return results


def ablate(cfg: AblateConfig, *, resume: str | None = None, fresh: bool = False, on_event: Events | None = None,
           argv=None, backend: str = "local", ray_address: str | None = None, workers: int | None = None):
    """Run (or resume) an ablation; returns (ablation run id, summary table, per-seed results table).

    ``backend``: where the cells still to run go (``local``: one after the other in this
    process; ``ray``: one task each on ``workers`` Ray workers, a local Ray instance unless
    ``ray_address`` names a cluster). The table does not depend on it.

    Bad input is refused before anything runs (:func:`plan`); a cell that fails is a row
    with status ``failed``. ``on_event`` (rad2cli.events): a "status" per cell reused,
    started and done, and the events of the cells run in this process."""
    from rad2cli.backends import LocalBackend, make_backend
    from rad2cli.tracking.runs import find_run, start_run

    base, jobs = plan(cfg, backend, ray_address, workers)
    parents = {"runs": [base["id"]] + ([find_run(resume)["id"]] if resume else [])}
    done = {} if fresh else finished_children({j.key for j in jobs}, CHILD_COMMAND)
    todo = [i for i, j in enumerate(jobs) if j.key not in done]
    # the backend starts (Ray: joins or starts an instance) only when there is work, before the run exists
    # a cell runs for minutes: queue none behind another (with two per worker, a cell waited
    # behind a 20-minute one while the other worker idled)
    pool = (make_backend(backend, ray_address, min(workers, len(todo)) if workers else None, in_flight=1) if todo
            else LocalBackend())
    cells = len(cfg.cells())
    config = {**asdict(cfg), "base": base["id"], "runner": cfg.runner, "cells": cells,
              "backend": pool.name if todo else backend, "workers": getattr(pool, "num_workers", 1)}
    with pool, start_run("ablate", config=config, seed=cfg.seed, parents=parents, argv=argv) as run:
        rows: dict[int, dict] = {}
        for i, j in enumerate(jobs):
            if j.key in done:
                emit(on_event, "status",
                     text=f"cell {i + 1}/{len(jobs)} {j.cell.label} seed {j.seed}: reusing {done[j.key]['id']}")
                rows[i] = result_row(done[j.key], cfg.clips_group, cfg.planner, reused=True)
        tasks = make_tasks(cfg, run.id, base["id"], jobs, todo, argv)
        rows.update(run_tasks(pool, tasks, todo, len(jobs), on_event))
        results = results_table(cfg, jobs, rows)
        summary = summarize(results, cfg.keys)
        write_outputs(run, cfg, base["id"], summary, results)
        run.update(results={"cells": cells, "runs": int(len(results)), "reused": int(results["reused"].sum()),
                            "failed": int((results["status"] != "finished").sum())})
        return run.id, summary, results
