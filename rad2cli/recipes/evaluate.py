"""``rad2 eval``: open- and closed-loop evaluation of a trained planner, with baselines.

Open loop, at every ``open_loop_every``-th step of each clip (observation at the logged
pose): ADE, FDE, CR, DCR, SCR of the first sample and of the best of M (lowest ADE),
plus constant velocity. Closed loop in BEV-Warp: a pretrain run's generator with one
candidate drawn at random per decision (the imitation baseline), or an rl run's
generator + discriminator with argmax (beside the IL generator it started from), and
the simulator's baseline planners on the same clips. Any dataset, curated or not, and
several in one call: each is evaluated as it would be alone, then pooled (``overall``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from rad2cli.backends import Execution
from rad2cli.engine.checkpoints import run_checkpoint, run_discriminator
from rad2cli.errors import Rad2InputError
from rad2cli.events import Events, emit
from rad2cli.overrides import FLAT
from rad2cli.sim.defaults import AGENTS, H_REUSE


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation settings."""

    candidates: int = 32
    """M candidates per decision."""
    sample_steps: int | None = None
    """Denoising steps K (None: the sampler's default, model.sample_steps or trunc_sample_steps)."""
    sampler: str | None = None
    """"ddim" or "truncated" (None: the one the generator was pretrained for; the other is refused)."""
    h_reuse: int = H_REUSE
    """Latched execution steps in closed loop."""
    agents: str = AGENTS
    """Other road users: "log" or "idm"."""
    replan_ttc_s: float | None = None
    """Asynchronous termination threshold (s); None: off."""
    open_loop_every: int = 10
    """Open-loop samples every this many steps of a clip."""
    baselines: tuple[str, ...] = ("log_replay", "constant_velocity", "pdm")
    """Simulator baselines evaluated on the same clips."""
    batch: int = 64
    """Environments simulated at once."""
    record: int = 8
    """Generator rollouts recorded for the viewer."""
    execution: Execution = field(default_factory=Execution, metadata={FLAT: True})
    """Where it runs: the closed-loop chunks (open loop stays in this process) and the networks (:class:`~rad2cli.backends.Execution`; its keys also flat:
    ``backend``, ``ray_address``, ``workers``, ``device``)."""

    def __post_init__(self):
        from rad2cli.models.encoders import check_sampler_name

        check_sampler_name(self.sampler)


def waiting_clips(clips) -> set[str]:
    """Ids of the clips where the logged expert waits with no one in front
    (:func:`rad2cli.data.summary.expert_waits`)."""
    from rad2cli.data.summary import expert_waits

    return {c.clip_id for c in clips if expert_waits(c)}


def by_wait(rollouts: pd.DataFrame, waits: set) -> pd.DataFrame:
    """Closed-loop metrics per planner on the clips where the expert waits unexplained
    (``expert_waits`` True) and on the rest (False). ``waits``: clip ids, or (dataset label,
    clip id) pairs matched against a ``dataset`` column (two versions of one dataset share ids)."""
    from rad2cli.sim.results import metrics_table

    if waits and isinstance(next(iter(waits)), tuple):
        flag = pd.Series(pd.MultiIndex.from_frame(rollouts[["dataset", "clip_id"]]).isin(list(waits)),
                         index=rollouts.index)
    else:
        flag = rollouts.clip_id.isin(waits)
    parts = [metrics_table(rollouts[flag == w]).assign(expert_waits=w) for w in (False, True) if (flag == w).any()]
    return pd.concat(parts, ignore_index=True)


def _given_discriminator(info: dict, own, path: str | Path, device):
    """The discriminator at ``path``, for an rl run only (``own``: the run's D, None otherwise)."""
    from rad2cli.models.checkpoint import load_discriminator

    if own is None:
        raise Rad2InputError(f"run {info['id']} is not an rl run; a discriminator scores an rl run's candidates",
                             field="discriminator")
    if not Path(path).is_file():
        raise Rad2InputError("no such discriminator checkpoint", file=path, field="discriminator")
    return load_discriminator(path, device).eval()


def eval_clip_ids(info: dict, ds, clips: int | None, seed: int) -> list[str]:
    """The run's held-out clips when evaluating on its own dataset, else all (or a sample)."""
    from rad2cli.engine.clips import sample_ids, select_clips

    split = Path(info["path"]) / "split.json"
    trained_on = (info.get("config") or {}).get("dataset")
    if trained_on == ds.ref and split.is_file():
        return sample_ids(json.loads(split.read_text())["val"], clips, seed)
    return select_clips(ds, clips, seed)


def open_loop_samples(gen, clips, cfg: EvalConfig, seed: int) -> dict[str, dict[str, np.ndarray]]:
    """Per-sample open-loop values (planner → ade, fde, CR, DCR, SCR arrays) of the generator's
    first sample, its best of M (lowest ADE) and constant velocity."""
    from rad2cli.engine.samples import build_samples, draw
    from rad2cli.geometry import to_local
    from rad2cli.sim.metrics import displacement_errors, open_loop_collisions, static_agents

    ss = build_samples(clips, cfg.open_loop_every, bev_cfg=gen.bev_cfg, obs_cfg=gen.obs_cfg, plan=gen.plan_cfg)
    sc = ss.scene
    per_wp = int(round(gen.plan_cfg.waypoint_dt_s / sc.dt))
    Tp = gen.plan_cfg.num_waypoints
    g = torch.Generator().manual_seed(seed)
    rows = {k: {"ade": [], "fde": [], "CR": [], "DCR": [], "SCR": []} for k in ("generator", f"generator best-of-{cfg.candidates}", "constant_velocity")}
    speed = np.linalg.norm(sc.agent_vel, axis=-1)
    static_all = static_agents(sc.agent_kind, speed, sc.agent_valid)  # (S, N)
    for lo in range(0, len(ss), 128):
        idx = np.arange(lo, min(lo + 128, len(ss)))
        obs, target, mask, pose = draw(ss, idx)
        with torch.inference_mode():
            pred = gen.sample(obs, cfg.candidates, cfg.sample_steps, generator=g, sampler=cfg.sampler)
            pred = pred.numpy().astype(np.float64)
        tgt, m = target.numpy().astype(np.float64), mask.numpy()
        B, M = pred.shape[:2]
        a, f = displacement_errors(pred.reshape(B * M, Tp, 2), np.repeat(tgt, M, 0), np.repeat(m, M, 0))
        a = a.reshape(B, M)
        best = np.argmin(np.where(np.isnan(a), np.inf, a), 1)
        s, t = ss.scene_idx[idx], ss.step[idx]
        fut = np.minimum(t[:, None] + per_wp * np.arange(1, Tp + 1)[None], sc.num_steps[s][:, None] - 1)  # (B, Tp)
        ap = sc.agent_pose[s[:, None], :, fut]  # (B, Tp, N, 3)
        ap = np.swapaxes(ap, 1, 2)  # (B, N, Tp, 3)
        local = to_local(ap[..., :2].reshape(B, -1, 2), pose).reshape(ap.shape[:3] + (2,))
        yaw = ap[..., 2] - pose[:, None, None, 2]
        size = np.broadcast_to(sc.agent_size[s][:, :, None, :], ap.shape[:3] + (2,))
        boxes = np.concatenate([local, yaw[..., None], size], -1)
        valid = np.swapaxes(sc.agent_valid[s[:, None], :, fut], 1, 2) & m[:, None, :]
        ego_size = sc.ego_size[s]
        start = np.zeros((B, 3))
        cv = np.zeros((B, Tp, 2))
        cv[..., 0] = obs.ego[:, 0].numpy()[:, None] * gen.plan_cfg.waypoint_dt_s * np.arange(1, Tp + 1)[None]
        for key, p in (("generator", pred[:, 0]), (f"generator best-of-{cfg.candidates}", pred[np.arange(B), best]),
                       ("constant_velocity", cv)):
            ade, fde = displacement_errors(p, tgt, m)
            col = open_loop_collisions(p, ego_size, boxes, valid, static_all[s], start_pose=start)
            r = rows[key]
            r["ade"].append(ade), r["fde"].append(fde)
            for k in ("CR", "DCR", "SCR"):
                r[k].append(col[k])
    return {key: {k: np.concatenate(v) for k, v in r.items()} for key, r in rows.items()}


def open_loop_table(samples: dict[str, dict[str, np.ndarray]]) -> pd.DataFrame:
    """One row per planner of :func:`open_loop_samples` (or of several, concatenated)."""
    from rad2cli.sim.metrics import open_loop_metrics

    return pd.DataFrame([{"planner": key, "samples": len(cat["ade"]),
                          **open_loop_metrics(cat["ade"], cat["fde"], {k: cat[k] for k in ("CR", "DCR", "SCR")})}
                         for key, cat in samples.items()])


def open_loop(gen, clips, cfg: EvalConfig, seed: int) -> pd.DataFrame:
    """Open-loop table: generator first sample, best of M, and constant velocity."""
    return open_loop_table(open_loop_samples(gen, clips, cfg, seed))


OVERALL = "overall"
"""The ``dataset`` label of the rows over every dataset of a several-dataset evaluation."""


def resolve_dataset(info: dict, ref: str, rl: bool):
    """Open ``ref`` for evaluating run ``info``: an rl run asked for a whole dataset that has
    ``*/eval`` subsets (a curated one) is evaluated on those (its held-out clips); any other
    dataset, curated or not, on all its clips (or the subset named)."""
    from rad2cli.data.store import open_dataset

    ds = open_dataset(ref)
    if rl and ds.subset is None and not (info.get("config") or {}).get("eval_on_all") \
            and any(k.split("/")[-1] == "eval" for k in ds.subsets):
        ds = open_dataset(f"{ds.version_ref}:eval")
    return ds


def dataset_labels(dss: list) -> list[str]:
    """Row labels: ``NAME[:SUBSET]``, or the full ``NAME@VERSION[:SUBSET]`` where two share a name."""
    short = [ds.name + (f":{ds.subset}" if ds.subset else "") for ds in dss]
    return [ds.ref if short.count(lab) > 1 else lab for ds, lab in zip(dss, short)]


def _planners(gen, disc, il, baselines, cfg: EvalConfig, seed: int, name: str = "rad2") -> list:
    """(planner, select rule, traced) triples: the run's planner (G + D with argmax for an rl
    run, else G with a random candidate), the IL generator an rl run started from, baselines.
    Built afresh per dataset so each dataset's numbers equal a call on it alone."""
    from rad2cli.models.planner import GeneratorPlanner

    planner = GeneratorPlanner(gen, cfg.candidates, cfg.sample_steps, seed=seed, discriminator=disc,
                               name=name if disc is not None else None, sampler=cfg.sampler)
    out = [(planner, "argmax" if disc is not None else "uniform", True)]
    if il is not None:  # the imitation baseline RL started from, on the same clips
        out.append((GeneratorPlanner(il, cfg.candidates, cfg.sample_steps, seed=seed, name="IL (random candidate)",
                                     sampler=cfg.sampler), "uniform", False))
    return out + [(b, "argmax", False) for b in baselines]


def _evaluate_one(ds, ids, models: dict, env_cfg, cfg: EvalConfig, backend, seed: int, on_event):
    """Open-loop samples, closed-loop rollouts, traces and the waiting clips
    (:func:`waiting_clips`) of one dataset's clips ``ids``."""
    from rad2cli.engine.closed_loop import PlannerSpec, closed_loop, closed_loop_inputs
    from rad2cli.sim.planners import make_planner

    clips = ds.clips(ids)
    emit(on_event, "status", text=f"open loop on {len(ids)} clips of {ds.ref}")
    samples = open_loop_samples(models["gen"], clips, cfg, seed)
    local = _planners(models["gen"], models["disc"], models["il"], [make_planner(b) for b in cfg.baselines], cfg, seed,
                      models.get("name", "rad2"))
    emit(on_event, "status", text=f"closed loop on {ds.ref}: {', '.join(p.name for p, _, _ in local)}")
    work = closed_loop_inputs(
        backend, ds, ids, clips, local=local,
        remote=[PlannerSpec("generator", "uniform", True, checkpoint=str(Path(models["ckpt"]).resolve()),
                            candidates=cfg.candidates, steps=cfg.sample_steps)]
        + [PlannerSpec(b) for b in cfg.baselines])
    rollouts, traces, _ = closed_loop(cfg=env_cfg, **work, backend=backend, seed=seed, record=cfg.record,
                                      batch=cfg.batch, groups=ds.objectives())
    return samples, rollouts, traces, waiting_clips(clips)


def _with_dataset(df: pd.DataFrame, label: str) -> pd.DataFrame:
    return df.assign(dataset=label)[["dataset", *df.columns]]


def combine(parts: list[tuple[str, dict, pd.DataFrame]]) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """(open-loop, closed-loop, rollouts) tables over (label, open-loop samples, rollouts) per
    dataset: rows per dataset, and with several datasets also ``overall`` rows computed
    from the pooled samples and rollouts (not averaged over datasets)."""
    from rad2cli.sim.results import metrics_table

    ol = [_with_dataset(open_loop_table(s), lab) for lab, s, _ in parts]
    cl = [_with_dataset(metrics_table(r), lab) for lab, _, r in parts]
    roll = pd.concat([_with_dataset(r, lab) for lab, _, r in parts], ignore_index=True)
    if len(parts) > 1:
        pooled = {k: {m: np.concatenate([s[k][m] for _, s, _ in parts]) for m in parts[0][1][k]} for k in parts[0][1]}
        ol.append(_with_dataset(open_loop_table(pooled), OVERALL))
        cl.append(_with_dataset(metrics_table(roll.drop(columns="dataset")), OVERALL))
    return pd.concat(ol, ignore_index=True), pd.concat(cl, ignore_index=True), roll


def _log(run, ol: pd.DataFrame, cl: pd.DataFrame, several: bool) -> None:
    """Metrics ``open_loop/PLANNER/K`` and ``closed_loop/PLANNER/K`` over all clips evaluated;
    with several datasets also ``…/DATASET/PLANNER/K`` per dataset."""
    for r in ol.itertuples(index=False):
        pre = "open_loop/" + (f"{r.dataset}/" if several and r.dataset != OVERALL else "")
        run.log_metrics(0, {f"{pre}{r.planner}/{k}": float(getattr(r, k)) for k in ("ADE", "FDE", "CR", "DCR", "SCR")})
    for _, r in cl[cl.clips == "all"].iterrows():
        pre = "closed_loop/" + (f"{r['dataset']}/" if several and r["dataset"] != OVERALL else "")
        run.log_metrics(0, {f"{pre}{r['planner']}/{k}": float(r[k])
                            for k in ("CR", "AF-CR", "Safety@1", "Safety@2", "EP-Mean", "EP@1.0", "EP@0.9")})


def evaluate(run_id: str, dataset: str | list[str] | tuple[str, ...] | None = None, *, clips: int | None = None,
             cfg: EvalConfig = EvalConfig(), seed: int = 0, checkpoint: str | None = None,
             on_event: Events | None = None, argv=None, parent_runs: tuple[str, ...] = (),
             extra_config: dict | None = None, discriminator: str | Path | None = None):
    """Evaluate the planner of run ``run_id`` on one or several datasets; returns (eval run
    id, open-loop table, closed-loop table), each with a ``dataset`` column (and ``overall``
    rows when several datasets are given).

    A pretrain run is evaluated as G with a random candidate per decision; an rl run as G +
    its trained D with argmax, beside the IL generator it started from. ``dataset``: refs
    ``NAME[@VERSION][:SUBSET]`` (default: the run's own; see :func:`resolve_dataset`);
    ``clips``: a seeded sample of this many clips per dataset; ``checkpoint``: "best" or
    "last" (None: best where saved, else last). ``parent_runs``: further runs named as
    parents before ``run_id`` (e.g. the ablation that asked for this eval);
    ``extra_config``: merged into the eval run's config (e.g. the cell key).
    ``discriminator``: a discriminator checkpoint scoring an rl run's candidates in place of
    its trained D (e.g. ``checkpoints/scorer.safetensors``, the supervised scorer); the
    planner is then named ``G + STEM`` (e.g. ``G + scorer``).
    ``on_event`` (rad2cli.events): a "status" as each open and closed loop starts."""
    from rad2cli.engine.recording import record_traces
    from rad2cli.models.checkpoint import load_generator
    from rad2cli.models.device import resolve_device
    from rad2cli.sim.env import EnvConfig
    from rad2cli.sim.results import write_tables
    from rad2cli.tracking.runs import find_run, start_run

    device = resolve_device(cfg.execution.device)
    info = find_run(run_id)
    ckpt = run_checkpoint(info, checkpoint)
    gen = load_generator(ckpt, device)
    gen.check_sampling_args(cfg.candidates, cfg.sample_steps, cfg.sampler)
    disc = run_discriminator(info, ckpt, device)
    if discriminator is not None:
        disc = _given_discriminator(info, disc, discriminator, device)
    refs = [dataset] if isinstance(dataset, str) else list(dataset or [])
    refs = refs or [r for r in [(info.get("config") or {}).get("dataset")] if r]
    if not refs:
        raise Rad2InputError("name the dataset to evaluate on with --dataset", field="dataset")
    dss = [resolve_dataset(info, r, disc is not None) for r in refs]
    if len({ds.ref for ds in dss}) != len(dss):
        raise Rad2InputError("the same dataset is named twice", field="dataset")
    labels = dataset_labels(dss)
    env_cfg = EnvConfig(h_reuse=cfg.h_reuse, agents=cfg.agents, replan_ttc_s=cfg.replan_ttc_s, plan=gen.plan_cfg,
                        obs=gen.obs_cfg, bev=gen.bev_cfg)
    ids = [eval_clip_ids(info, ds, clips, seed) for ds in dss]
    il = None
    if disc is not None:
        il = load_generator(run_checkpoint(find_run(info["config"]["generator_run"])), device)
    config = {"run": info["id"], "checkpoint": str(ckpt),
              **({"discriminator": str(discriminator)} if discriminator is not None else {}), "dataset": ", ".join(ds.ref for ds in dss),
              "clips": sum(map(len, ids)), **asdict(cfg), **(extra_config or {})}
    backend = cfg.execution.make_backend()
    if disc is not None and backend.name != "local":
        raise Rad2InputError("rl runs are evaluated on the local backend", field="backend")
    name = "rad2" if discriminator is None else f"G + {Path(discriminator).stem}"
    models = {"gen": gen, "disc": disc, "il": il, "ckpt": ckpt, "name": name}
    parents = {"datasets": list(dict.fromkeys(ds.version_ref for ds in dss)), "runs": [*parent_runs, info["id"]]}
    with backend, start_run("eval", config=config, seed=seed, parents=parents, argv=argv) as run:
        from rad2cli.config_files import write_toml

        write_toml(run.path / "config.toml", cfg, run={"run": info["id"], "dataset": [ds.ref for ds in dss], "seed": seed,
                                                       **({"clips": clips} if clips is not None else {}),
                                                       **({"checkpoint": checkpoint} if checkpoint else {})})
        (run.path / "clips.json").write_text(json.dumps(ids[0] if len(dss) == 1 else dict(zip(labels, ids))))
        parts, traces, waits = [], [], set()
        for lab, ds, cids in zip(labels, dss, ids):
            samples, rollouts, tr, w = _evaluate_one(ds, cids, models, env_cfg, cfg, backend, seed, on_event)
            parts.append((lab, samples, rollouts))
            traces += tr
            waits |= {(lab, c) for c in w}
        ol, cl, roll = combine(parts)
        tables = {"open_loop": ol, "closed_loop": cl, "rollouts": roll}
        if waits:  # one unmodelled signal must not decide EP-Mean: the metrics with and without those clips
            tables["closed_loop_by_wait"] = by_wait(roll, waits)
        write_tables(run.path / "results", tables)
        _log(run, ol, cl, len(dss) > 1)
        if traces:
            record_traces(run.path / "recording.rrd", run.id, traces)
        return run.id, ol, cl
