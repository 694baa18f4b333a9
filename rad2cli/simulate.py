"""``rad2 sim run``: baseline planners driving clips of a dataset in BEV-Warp, as a run."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from rad2cli.data.store import open_dataset
from rad2cli.errors import Rad2InputError
from rad2cli.tracking.runs import start_run


def select_clips(ds, clips: int | None, seed: int, scenario: str | None = None) -> list:
    """Clip ids: all, or a seeded sample of ``clips`` of them (optionally one scenario family)."""
    df = ds.clips_table
    if scenario is not None:
        df = df[df.scenario == scenario]
    ids = list(df.clip_id)
    if not ids:
        raise Rad2InputError(f"dataset {ds.ref} has no clips" + (f" of scenario {scenario!r}" if scenario else ""),
                             field="clips")
    return sample_ids(ids, clips, seed)


def sample_ids(ids: list[str], n: int | None, seed: int) -> list[str]:
    """A seeded sample of ``n`` ids in their original order (all when n is None or ≥ len)."""
    if n is None:
        return list(ids)
    if n < 1:
        raise Rad2InputError("--clips must be at least 1", field="clips")
    if n >= len(ids):
        return list(ids)
    rng = np.random.default_rng(seed)
    return [ids[i] for i in sorted(rng.choice(len(ids), size=n, replace=False))]


def record_traces(path, run_id: str, traces) -> None:
    """Write rollout traces into the run's Rerun recording (the viewer is optional)."""
    from rad2cli.viz.recording import Recorder
    from rad2cli.viz.scene import log_rollout

    with Recorder(path, run_id, "sim") as rec:
        for tr in traces:
            log_rollout(rec, tr)


def closed_loop(clips, planners, cfg, *, seed: int = 0, record: int = 0, batch: int = 64, name_traces: bool = False,
                on_chunk=None):
    """Roll each planner out on ``clips`` in chunks of ``batch`` environments.

    planners: (planner, select, traced) triples; the first ``record`` clips of traced
    planners are kept as traces (their clip ids prefixed ``<planner>.`` with ``name_traces``,
    so several planners' rollouts of a clip stay apart in one recording). Each chunk is packed once and shares one reference-BEV
    cache across planners. Returns (rollouts table in planner order, traces).
    """
    import pandas as pd

    from rad2cli.sim.bev import RasterProvider
    from rad2cli.sim.results import rollout_table
    from rad2cli.sim.rollout import run_closed_loop
    from rad2cli.sim.scene import pack_scenes

    tables = [[] for _ in planners]
    traces = []
    for lo in range(0, len(clips), batch):
        chunk = clips[lo:lo + batch]
        scene = pack_scenes(chunk)
        provider = RasterProvider(cfg.bev)
        for k, (p, select, traced) in enumerate(planners):
            want = [i for i in range(len(chunk)) if lo + i < record] if traced else []
            res, tr = run_closed_loop(scene, p, cfg, select=select, seed=seed, trace_envs=want, provider=provider)
            tables[k].append(rollout_table(scene, res, planner=p.name))
            for t in tr:
                t.rollout = lo + t.rollout
                if name_traces:
                    t.clip_id = f"{p.name}.{t.clip_id}"
            traces.extend(tr)
        if on_chunk is not None:
            on_chunk(len(chunk))
    return pd.concat([t for ts in tables for t in ts], ignore_index=True), traces


def simulate(dataset: str, planners: list[str], *, clips: int | None = None, h_reuse: int = 4, seed: int = 0,
             record: int = 8, batch: int = 64, scenario: str | None = None, on_progress=None):
    """Run each planner closed-loop on the dataset's clips; returns (run id, metrics, rollouts)."""
    from rad2cli.sim.env import EnvConfig
    from rad2cli.sim.planners import make_planner
    from rad2cli.sim.results import metrics_table, write_tables

    if h_reuse < 1:
        raise Rad2InputError("--h-reuse must be at least 1", field="h_reuse")
    planner_objs = [make_planner(p) for p in planners]
    ds = open_dataset(dataset)
    ids = select_clips(ds, clips, seed, scenario)
    cfg = EnvConfig(h_reuse=h_reuse)
    config = {"dataset": ds.ref, "planners": planners, "clips": len(ids), "h_reuse": h_reuse, "batch": batch,
              "record": record, "scenario": scenario, "env": asdict(cfg)}
    with start_run("sim run", config=config, seed=seed, parents={"datasets": [ds.ref]}) as run:
        rollouts, traces = closed_loop(ds.clips(ids), [(p, "argmax", True) for p in planner_objs], cfg, seed=seed,
                                       record=record, batch=batch, name_traces=True,
                                       on_chunk=lambda n: on_progress(n * len(planner_objs)) if on_progress else None)
        metrics = metrics_table(rollouts)
        write_tables(run.path / "results", {"closed_loop": metrics, "rollouts": rollouts})
        for _, r in metrics[metrics.clips == "all"].iterrows():
            run.log_metrics(0, {f"{r['planner']}/{k}": float(r[k]) for k in ("CR", "AF-CR", "Safety@1", "Safety@2",
                                                                              "EP-Mean", "EP@1.0", "EP@0.9", "reward")})
        if traces:
            try:
                import rad2cli.viz  # noqa: F401
            except ImportError:
                pass
            else:
                record_traces(run.path / "recording.rrd", run.id, traces)
                run.update(recording={"rollouts": len(traces)})
        return run.id, metrics, rollouts
