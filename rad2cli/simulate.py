"""``rad2 sim run``: baseline planners driving clips of a dataset in BEV-Warp, as a run."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from rad2cli.data.store import open_dataset
from rad2cli.errors import Rad2InputError
from rad2cli.sim.env import EnvConfig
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


def closed_loop(clips, planners, cfg, *, seed: int = 0, record: int = 0, batch: int = 64, rollouts: int = 1,
                groups: dict[str, str] | None = None, on_chunk=None, record_candidates: bool = False,
                keep_results: bool = False):
    """Roll each planner out on ``clips`` in chunks of about ``batch`` environments.

    planners: (planner, select, traced) triples (select: a Selector or rule name);
    ``rollouts`` environments per clip (a group from the same initial state, rollout
    index 0..G−1); the first ``record`` clips of traced planners are kept as traces
    (rollout 0). Each chunk of clips is packed once and shares one reference-BEV cache
    across planners. Every environment draws from its own seed (run seed, clip, rollout),
    so tables do not depend on ``batch``. Returns (rollouts table in planner order,
    traces, results) with ``results`` the (scene, RolloutResult) pairs when
    ``keep_results`` (else empty).
    """
    import pandas as pd

    from rad2cli.sim.bev import RasterProvider
    from rad2cli.sim.results import rollout_table
    from rad2cli.sim.rollout import run_closed_loop
    from rad2cli.sim.scene import pack_scenes

    if rollouts < 1:
        raise Rad2InputError("--rollouts must be at least 1", field="rollouts")
    per_chunk = max(1, batch // rollouts)
    tables = [[] for _ in planners]
    traces, results = [], []
    for lo in range(0, len(clips), per_chunk):
        chunk = clips[lo:lo + per_chunk]
        scene = pack_scenes(chunk)
        provider = RasterProvider(cfg.bev)
        scene_idx = np.repeat(np.arange(len(chunk)), rollouts)
        rollout_idx = np.tile(np.arange(rollouts), len(chunk))
        for k, (p, select, traced) in enumerate(planners):
            want = [i * rollouts for i in range(len(chunk)) if lo + i < record] if traced else []
            res, tr = run_closed_loop(scene, p, cfg, scene_idx=scene_idx, rollout_idx=rollout_idx, select=select,
                                      seed=seed, trace_envs=want, provider=provider,
                                      record_candidates=record_candidates)
            tables[k].append(rollout_table(scene, res, planner=p.name, groups=groups, rollout_idx=rollout_idx))
            for t in tr:
                t.rollout = lo + t.rollout // rollouts
            traces.extend(tr)
            if keep_results:
                results.append((p.name, scene, res))
        if on_chunk is not None:
            on_chunk(len(chunk))
    df = pd.concat([t for ts in tables for t in ts], ignore_index=True)
    return df, traces, results


@dataclass(frozen=True)
class SimConfig:
    """What ``rad2 sim run`` simulates."""

    planners: tuple[str, ...] = ("pdm",)
    """Baseline planners (log_replay, constant_velocity, pdm)."""
    clips: int | None = None
    """A seeded sample of this many clips (None: all)."""
    scenario: str | None = None
    """Only clips of this scenario family."""
    record: int = 8
    """Rollouts recorded for the viewer per planner."""
    batch: int = 64
    """Environments simulated at once (results do not depend on it)."""
    env: EnvConfig = field(default_factory=EnvConfig)

    def __post_init__(self):
        if not self.planners:
            raise Rad2InputError("name at least one planner", field="planner")
        if self.batch < 1:
            raise Rad2InputError("--batch must be at least 1", field="batch")
        if self.record < 0:
            raise Rad2InputError("--record must be at least 0", field="record")


def simulate(dataset: str, cfg: SimConfig = SimConfig(), *, seed: int = 0, on_progress=None, argv=None):
    """Run each planner closed-loop on the dataset's clips; returns (run id, metrics, rollouts)."""
    from rad2cli.sim.planners import make_planner
    from rad2cli.sim.results import metrics_table, write_tables

    planner_objs = [make_planner(p) for p in cfg.planners]
    ds = open_dataset(dataset)
    ids = select_clips(ds, cfg.clips, seed, cfg.scenario)
    config = {"dataset": ds.ref, **asdict(cfg), "clips": len(ids)}
    with start_run("sim run", config=config, seed=seed, parents={"datasets": [ds.version_ref]}, argv=argv) as run:
        rollouts, traces, _ = closed_loop(ds.clips(ids), [(p, "argmax", True) for p in planner_objs], cfg.env,
                                          seed=seed, record=cfg.record, batch=cfg.batch, groups=ds.objectives(),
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
