"""The closed-loop engine the stages share: planners driving chunks of clips in BEV-Warp.

:class:`PlannerSpec` (a planner by name or by checkpoint paths) and :class:`ChunkSpec`
(a chunk of clips by reference) are what a worker receives; :func:`run_chunk` rolls a
chunk out (a worker's caches: :func:`cached`); :func:`closed_loop` splits clips into
chunks (:func:`chunk_specs`) and maps them over a backend (:mod:`rad2cli.backends`).
``rad2 sim run`` (:mod:`rad2cli.recipes.simulate`), ``rad2 eval``, ``rad2 curate`` and
``rad2 rl`` drive their planners through it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rad2cli.errors import Rad2InputError
from rad2cli.events import Events, emit
from rad2cli.sim.env import EnvConfig


@dataclass(frozen=True)
class PlannerSpec:
    """How a worker builds a planner itself: a baseline by name, or the generator (with an
    optional discriminator) from checkpoint paths; never a pickled model.

    weights: new generator / discriminator weights for this batch (a state dict, or a
    Ray ``ObjectRef`` to one, put once by the driver) loaded over the checkpoints;
    ``weights_version`` names them, so a worker loads each version once (RL).
    """

    name: str
    """A baseline (log_replay, constant_velocity, pdm) or "generator"."""
    select: str = "argmax"
    """Selection rule: argmax, uniform/random or softmax."""
    traced: bool = False
    """Keep viewer traces of the first ``record`` clips."""
    checkpoint: str | None = None
    """Generator checkpoint (.safetensors), absolute path; "generator" only."""
    candidates: int = 32
    """M candidates per decision."""
    steps: int | None = None
    """DDIM steps K (None: the model's default)."""
    discriminator: str | None = None
    """Discriminator checkpoint reranking the candidates (None: uniform scores)."""
    label: str | None = None
    """Planner name in the tables (default: the planner's own)."""
    weights: Any = None
    """(generator state, discriminator state) for this batch, or None; see the class doc."""
    weights_version: int = 0
    """Cache key of ``weights``."""

    def __post_init__(self):
        if self.name == "generator" and not self.checkpoint:
            raise Rad2InputError("the generator planner needs a checkpoint", field="checkpoint")


@dataclass(frozen=True)
class ChunkSpec:
    """One task: everything a worker needs to roll out a chunk of clips, by reference.

    Either ``dataset_path`` + ``clip_ids`` (workers read the clips themselves) or ``clips``
    (in-process only). ``first``: index of the chunk's first clip among all clips of the
    call (trace numbering, recording). ``planners``: PlannerSpecs, or (planner, select,
    traced) triples of built planners (in-process only).
    """

    clip_ids: tuple[str, ...]
    planners: tuple
    env: EnvConfig
    seed: int
    rollouts: int = 1
    first: int = 0
    record: int = 0
    dataset_path: str | None = None
    groups: dict | None = None
    record_candidates: bool = False
    keep_results: bool = False
    clips: tuple | None = None

    @property
    def shard_key(self) -> str:
        """Chunks of the same clips go to the same worker (its reference-BEV cache)."""
        return self.clip_ids[0] if self.clip_ids else ""


@dataclass
class ChunkResult:
    """A chunk's rollout tables (one per planner), viewer traces and (planner name, scene,
    RolloutResult) triples when ``keep_results``."""

    tables: list
    traces: list
    results: list


_WORKER_CACHE: dict[str, dict] = {"datasets": {}, "providers": {}, "planners": {}, "scenes": {}}
"""Per-process caches of a worker (datasets, reference-BEV providers, built planners),
kept between tasks; a few entries each (oldest dropped first). "scenes": packed scenes
of RL workers (the driver's train scene)."""
_CACHE_ENTRIES = {"datasets": 4, "providers": 2, "planners": 8, "scenes": 2}


def cached(kind: str, key, build):
    c = _WORKER_CACHE[kind]
    if key in c:
        c[key] = c.pop(key)  # most recent last
        return c[key]
    v = build()
    c[key] = v
    while len(c) > _CACHE_ENTRIES[kind]:
        c.pop(next(iter(c)))
    return v


def _resolve(obj):
    """A state dict, or a Ray ObjectRef to one."""
    if obj is not None and type(obj).__name__ == "ObjectRef":
        import ray

        return ray.get(obj)
    return obj


def build_planner(spec: PlannerSpec):
    """The planner a spec describes (cached per process by spec, without its weights)."""
    if spec.name != "generator":
        from rad2cli.sim.planners import make_planner

        def build_baseline():
            p = make_planner(spec.name)
            if spec.label:
                p.name = spec.label
            return p

        return cached("planners", (spec.name, spec.label), build_baseline)

    def build():
        from rad2cli.models.checkpoint import load_discriminator, load_generator
        from rad2cli.models.planner import GeneratorPlanner

        disc = load_discriminator(spec.discriminator) if spec.discriminator else None
        p = GeneratorPlanner(load_generator(spec.checkpoint), spec.candidates, spec.steps, discriminator=disc,
                             name=spec.label)
        p.weights_version = 0
        return p

    p = cached("planners", (spec.checkpoint, spec.discriminator, spec.candidates, spec.steps, spec.label), build)
    if spec.weights is not None and p.weights_version != spec.weights_version:
        g_state, d_state = (_resolve(w) for w in _resolve(spec.weights))
        if g_state is not None:
            p.gen.load_state_dict(g_state)
        if d_state is not None and p.disc is not None:
            p.disc.load_state_dict(d_state)
        p.weights_version = spec.weights_version
    return p


def run_chunk(spec: ChunkSpec) -> ChunkResult:
    """Roll every planner out on one chunk of clips (``rollouts`` environments per clip,
    rollout index 0..G−1). The chunk is packed once and its reference BEVs are shared
    across planners (and across chunks of the same worker when read from a dataset)."""
    from rad2cli.sim.bev import RasterProvider
    from rad2cli.sim.results import rollout_table
    from rad2cli.sim.rollout import run_closed_loop
    from rad2cli.sim.scene import pack_scenes

    if spec.clips is not None:
        clips = list(spec.clips)
        provider = RasterProvider(spec.env.bev)
    else:
        from rad2cli.data.store import Dataset

        ds = cached("datasets", spec.dataset_path, lambda: Dataset(spec.dataset_path))
        clips = ds.clips(list(spec.clip_ids))
        provider = cached("providers", (spec.dataset_path, spec.env.bev), lambda: RasterProvider(spec.env.bev))
    G, lo = spec.rollouts, spec.first
    scene = pack_scenes(clips)
    scene_idx = np.repeat(np.arange(len(clips)), G)
    rollout_idx = np.tile(np.arange(G), len(clips))
    out = ChunkResult([], [], [])
    for entry in spec.planners:
        if isinstance(entry, PlannerSpec):
            p, select, traced = build_planner(entry), entry.select, entry.traced
        else:
            p, select, traced = entry
        want = [i * G for i in range(len(clips)) if lo + i < spec.record] if traced else []
        res, tr = run_closed_loop(scene, p, spec.env, scene_idx=scene_idx, rollout_idx=rollout_idx, select=select,
                                  seed=spec.seed, trace_envs=want, provider=provider,
                                  record_candidates=spec.record_candidates)
        out.tables.append(rollout_table(scene, res, planner=p.name, groups=spec.groups, rollout_idx=rollout_idx))
        for t in tr:
            t.rollout = lo + t.rollout // G
        out.traces.extend(tr)
        if spec.keep_results:
            out.results.append((p.name, scene, res))
    return out


def chunk_specs(clip_ids, planners, cfg, *, seed: int = 0, record: int = 0, batch: int = 64, rollouts: int = 1,
                groups: dict[str, str] | None = None, record_candidates: bool = False, keep_results: bool = False,
                dataset_path: str | None = None, clips=None) -> list[ChunkSpec]:
    """Split the clips into chunks of about ``batch`` environments (``batch // rollouts``
    clips each, at least one), one ChunkSpec each."""
    if rollouts < 1:
        raise Rad2InputError("--rollouts must be at least 1", field="rollouts")
    per_chunk = max(1, batch // rollouts)
    out = []
    for lo in range(0, len(clip_ids), per_chunk):
        ids = tuple(clip_ids[lo:lo + per_chunk])
        out.append(ChunkSpec(ids, tuple(planners), cfg, seed, rollouts, lo, record, dataset_path,
                             {c: groups[c] for c in ids if c in groups} if groups else None,
                             record_candidates, keep_results,
                             tuple(clips[lo:lo + per_chunk]) if clips is not None else None))
    return out


def closed_loop_inputs(backend, dataset, clip_ids, clips, local: list, remote: list) -> dict:
    """``clips``/``planners``/``dataset``/``clip_ids`` for :func:`closed_loop` on ``backend``:
    in this process the loaded clips and the built (planner, select, traced) triples
    ``local``; elsewhere the dataset reference, the clip ids and the PlannerSpecs
    ``remote`` (workers read clips and checkpoints themselves)."""
    if backend.name == "local":
        return {"clips": clips, "planners": local}
    return {"clips": None, "planners": remote, "dataset": dataset, "clip_ids": clip_ids}


def closed_loop(clips, planners, cfg, *, seed: int = 0, record: int = 0, batch: int = 64, rollouts: int = 1,
                groups: dict[str, str] | None = None, on_event: Events | None = None, record_candidates: bool = False,
                keep_results: bool = False, backend=None, dataset=None, clip_ids=None):
    """Roll each planner out on ``clips`` in chunks of about ``batch`` environments.

    planners: (planner, select, traced) triples (select: a Selector or rule name) or
    :class:`PlannerSpec` s; ``rollouts`` environments per clip (a group from the same
    initial state, rollout index 0..G−1); the first ``record`` clips of traced planners
    are kept as traces (rollout 0). Each chunk of clips is packed once and shares one
    reference-BEV cache across planners. Every environment draws from its own seed (run
    seed, clip, rollout), so tables depend neither on ``batch`` nor on the backend.

    backend: where chunks run (default :class:`~rad2cli.backends.LocalBackend`). Instead
    of clip objects, pass ``dataset`` (a Dataset, or its folder) and ``clip_ids`` (and
    ``clips=None``); a backend other than local needs these and PlannerSpecs (workers
    read clips and checkpoints themselves). Returns (rollouts table in planner order,
    traces, results) with ``results`` the (planner name, scene, RolloutResult) triples
    when ``keep_results`` (else empty). ``on_event`` gets "advance" {"n": clips × planners}
    as each chunk arrives (rad2cli.events).
    """
    import pandas as pd

    from rad2cli.backends import LocalBackend

    backend = backend if backend is not None else LocalBackend()
    remote = not isinstance(backend, LocalBackend)
    if clips is None:
        if dataset is None or clip_ids is None:
            raise ValueError("closed_loop needs clips, or dataset and clip_ids")
        path = str(Path(getattr(dataset, "path", dataset)).resolve())
        ids = list(clip_ids)
    else:
        if remote:
            raise ValueError(f"the {backend.name} backend reads clips itself: pass dataset= and clip_ids=")
        path, ids = None, [c.clip_id for c in clips]
    if remote and not all(isinstance(p, PlannerSpec) for p in planners):
        raise ValueError(f"the {backend.name} backend builds planners from PlannerSpecs")
    specs = chunk_specs(ids, planners, cfg, seed=seed, record=record, batch=batch, rollouts=rollouts, groups=groups,
                        record_candidates=record_candidates, keep_results=keep_results, dataset_path=path,
                        clips=clips)
    def arrived(i: int, _) -> None:  # chunk i: its clips, each by every planner
        emit(on_event, "advance", n=len(specs[i].clip_ids) * len(planners))

    done = backend.map(run_chunk, specs, on_result=arrived if on_event is not None else None)
    tables = [t for k in range(len(planners)) for r in done for t in r.tables[k:k + 1]]
    traces = [t for r in done for t in r.traces]
    results = [x for r in done for x in r.results]
    if not tables:
        return pd.DataFrame(), traces, results
    return pd.concat(tables, ignore_index=True), traces, results
