"""``rad2 sim run``: baseline planners driving clips of a dataset in BEV-Warp, as a run."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from rad2cli.backends import Execution
from rad2cli.data.store import open_dataset
from rad2cli.engine.clips import select_clips
from rad2cli.engine.closed_loop import PlannerSpec, closed_loop, closed_loop_inputs
from rad2cli.engine.recording import record_traces
from rad2cli.errors import Rad2InputError
from rad2cli.events import Events, emit
from rad2cli.overrides import FLAT
from rad2cli.sim.env import EnvConfig
from rad2cli.tracking.runs import start_run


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
    execution: Execution = field(default_factory=Execution, metadata={FLAT: True})
    """Where it runs: the chunks (``device`` unused: the baselines have no networks) (:class:`~rad2cli.backends.Execution`; its keys also flat:
    ``backend``, ``ray_address``, ``workers``, ``device``)."""

    def __post_init__(self):
        if not self.planners:
            raise Rad2InputError("name at least one planner", field="planner")
        if self.batch < 1:
            raise Rad2InputError("--batch must be at least 1", field="batch")
        if self.record < 0:
            raise Rad2InputError("--record must be at least 0", field="record")


def simulate(dataset: str, cfg: SimConfig = SimConfig(), *, seed: int = 0, on_event: Events | None = None, argv=None):
    """Run each planner closed-loop on the dataset's clips; returns (run id, metrics, rollouts).
    ``on_event`` (rad2cli.events): "stage" simulating (rollouts), clips × planners, then an
    "advance" per chunk."""
    from rad2cli.sim.planners import make_planner
    from rad2cli.sim.results import metrics_table, write_tables

    planner_objs = [make_planner(p) for p in cfg.planners]
    ds = open_dataset(dataset)
    ids = select_clips(ds, cfg.clips, seed, cfg.scenario)
    config = {"dataset": ds.ref, **asdict(cfg), "clips": len(ids)}
    backend = cfg.execution.make_backend()
    with backend, start_run("sim run", config=config, seed=seed, parents={"datasets": [ds.version_ref]},
                            argv=argv) as run:
        work = closed_loop_inputs(backend, ds, ids, ds.clips(ids) if backend.name == "local" else None,
                                  local=[(p, "argmax", True) for p in planner_objs],
                                  remote=[PlannerSpec(p, "argmax", True) for p in cfg.planners])
        emit(on_event, "stage", name="simulating (rollouts)", total=len(ids) * len(planner_objs), unit="rollouts")
        rollouts, traces, _ = closed_loop(cfg=cfg.env, **work, backend=backend,
                                          seed=seed, record=cfg.record, batch=cfg.batch, groups=ds.objectives(),
                                          on_event=on_event)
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
