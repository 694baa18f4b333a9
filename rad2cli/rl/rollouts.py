"""Where an RL batch's rollouts run: tasks of a few clips each, in this process or on Ray workers.

The learner stays in the driver. A batch is always rolled out in the same tasks —
``clips_per_task`` clips, all G rollouts of each, balanced by clip length
(:func:`shard_envs`) — one after
another in this process on the local backend, or as Ray tasks. That is what makes the
results the same on both backends and for any number of workers: every environment
draws from its own seed (run seed, clip, rollout index), and torch's batched kernels
see the same batches wherever a task runs (they round differently, in the last digits,
for another batch composition, which can flip a near-tie between candidates; so the
task size is a setting and results depend on it, never on the backend).

On Ray, the driver puts the current generator and discriminator weights into the object
store once per batch (:func:`put_weights`); a task names them by reference, together
with the dataset path, the ids of the clips the driver's scene packs, and the
environments' clips and rollout indices (:class:`CollectTask`). A worker reads and packs that scene once (the same arrays as the
driver's: packing pads to the longest clip and the most agents), keeps its
reference-BEV cache between batches (tasks are sharded by their first clip, so the same
clips return to the same worker), builds the planner once from the checkpoints and loads
each new weights version once (:func:`run_collect_task`). :func:`merge_results` puts the
tasks' rollout records back into the order one call over the whole batch records them
(environments in batch order, decisions by loop iteration, then environment).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, fields

import numpy as np

from rad2cli.sim.decisions import DecisionLog
from rad2cli.sim.env import EnvConfig, RolloutResult
from rad2cli.sim.selection import Selector


@dataclass(frozen=True)
class CollectTask:
    """One shard of a batch, by reference.

    scene_clip_ids: the clips of the driver's scene, in its order (the worker packs them,
    once); scene_idx (E,): each environment's clip, a row of that scene; rollout_idx
    (E,): as :func:`~rad2cli.sim.rollout.run_closed_loop`. planner: a
    :class:`~rad2cli.engine.closed_loop.PlannerSpec` of the generator + discriminator with this
    batch's weights reference. select: the exploring selection rule.
    """

    dataset_path: str
    scene_clip_ids: tuple[str, ...]
    scene_idx: tuple[int, ...]
    rollout_idx: tuple[int, ...]
    planner: object
    select: Selector
    env: EnvConfig
    seed: int

    @property
    def shard_key(self) -> str:
        """The same clips go to the same worker (its reference-BEV cache)."""
        return self.scene_clip_ids[self.scene_idx[0]] if self.scene_idx else ""


def rollout_shard(scene, planner, provider, env_cfg: EnvConfig, scene_idx, rollout_idx, select: Selector,
                  seed: int) -> RolloutResult:
    """One task's rollouts (environments ``scene_idx`` (E,) of ``scene``) with the
    exploring selection, candidates recorded; decision ``env`` indices are the task's."""
    from rad2cli.sim.rollout import run_closed_loop

    res, _ = run_closed_loop(scene, planner, env_cfg, scene_idx=np.asarray(scene_idx, np.int64),
                             rollout_idx=np.asarray(rollout_idx, np.int64), select=select,
                             seed=seed, provider=provider, record_candidates=True)
    return res


def run_collect_task(task: CollectTask) -> RolloutResult:
    """Worker side of a task: the dataset, the packed scene, the reference-BEV provider and
    the planner come from the worker's caches; this batch's weights from the object store."""
    from rad2cli.data.store import Dataset
    from rad2cli.sim.bev import RasterProvider
    from rad2cli.sim.scene import pack_scenes
    from rad2cli.engine.closed_loop import build_planner, cached

    ds = cached("datasets", task.dataset_path, lambda: Dataset(task.dataset_path))
    provider = cached("providers", (task.dataset_path, task.env.bev), lambda: RasterProvider(task.env.bev))
    scene = cached("scenes", (task.dataset_path, task.scene_clip_ids),
                    lambda: pack_scenes(ds.clips(list(task.scene_clip_ids))))
    return rollout_shard(scene, build_planner(task.planner), provider, task.env, task.scene_idx, task.rollout_idx,
                         task.select, task.seed)


def shard_envs(scene_idx: np.ndarray, clips_per_task: int, lengths: np.ndarray | None = None) -> list[np.ndarray]:
    """Environment indices per task: each task all environments of up to
    ``clips_per_task`` of the batch's distinct clips. With ``lengths`` (steps per scene
    row) the clips are balanced across the tasks: longest first, dealt out in snake order
    (0, 1, …, n−1, n−1, …, 0, …), so that parallel tasks take about as long (the slowest
    task bounds a batch on Ray); else in order of first appearance. Depends only on the
    batch, never on the number of workers."""
    scene_idx = np.asarray(scene_idx, np.int64)
    _, first = np.unique(scene_idx, return_index=True)
    order = scene_idx[np.sort(first)]
    per = max(1, int(clips_per_task))
    n = -(-len(order) // per)
    if lengths is None or n <= 1:
        groups = [order[lo:lo + per] for lo in range(0, len(order), per)]
    else:
        ranked = order[np.argsort(-np.asarray(lengths)[order], kind="stable")]
        i = np.arange(len(ranked))
        lap, pos = np.divmod(i, n)
        task = np.where(lap % 2 == 0, pos, n - 1 - pos)
        groups = [ranked[task == t] for t in range(n)]
    return [np.flatnonzero(np.isin(scene_idx, g)) for g in groups]


_VERSIONS = itertools.count(1)


def put_weights(backend, gen, disc, gen_ref=None) -> tuple[tuple, object, int]:
    """((generator ref, discriminator ref), generator ref, version) for this batch on a Ray
    backend: the discriminator's weights go into the object store every batch, the
    generator's only when ``gen_ref`` is None (they changed: OGO updates them once per
    buffer turnover)."""
    def put(model):
        return backend.put({k: v.detach().to("cpu", copy=True) for k, v in model.state_dict().items()})  # workers run on CPU

    gen_ref = put(gen) if gen_ref is None else gen_ref
    return (gen_ref, put(disc)), gen_ref, next(_VERSIONS)


def merge_results(parts: list[RolloutResult], envs: list[np.ndarray], num_envs: int, num_steps: int) -> RolloutResult:
    """One rollout record from shards: ``envs[i]`` (E_i,) are shard i's environments in
    the batch. Per-step arrays are padded to ``num_steps`` (NaN / False past a shard's
    last step, as one call leaves them); decisions are ordered by loop iteration (step −
    start), then environment, as one call records them."""
    out = {}
    for f in fields(RolloutResult):
        vals = [getattr(p, f.name) for p in parts]
        if f.name == "decision_log" or all(v is None for v in vals):
            continue
        if f.name == "t_max_s":
            out[f.name] = vals[0]
            continue
        first = np.asarray(vals[0])
        shape = (num_envs,) + ((num_steps,) + first.shape[2:] if first.ndim >= 2 else ())
        fill = False if first.dtype == bool else (np.nan if first.dtype.kind == "f" else 0)
        a = np.full(shape, fill, dtype=first.dtype)
        for v, e in zip(vals, envs):
            v = np.asarray(v)
            if v.ndim >= 2:
                a[e, :v.shape[1]] = v
            else:
                a[e] = v
        out[f.name] = a
    res = RolloutResult(**out)
    logs = []
    for p, e in zip(parts, envs):
        lg = p.decision_log
        if not len(lg):
            continue
        logs.append(DecisionLog(**{**{f.name: getattr(lg, f.name) for f in fields(DecisionLog)},
                                   "env": e[lg.env]}))
    if not logs:
        res.decision_log = parts[0].decision_log
        return res
    log = DecisionLog.cat(logs)
    start = res.start if res.start is not None else np.zeros(num_envs, np.int64)
    order = np.lexsort((log.env, log.step - start[log.env]))
    res.decision_log = log.select(order)
    return res


def collect_batch(scene, scene_idx, rollout_idx, select: Selector,
                  env_cfg: EnvConfig, seed: int, clips_per_task: int, *, local=None, remote=None) -> RolloutResult:
    """The rollouts of one batch (environments ``scene_idx`` (B,) of the packed ``scene``)
    in tasks of ``clips_per_task`` clips: ``local=(planner, provider)`` runs them here,
    ``remote=(backend, dataset_path, planner_spec)`` as tasks on ``backend``. The same
    record either way."""
    scene_idx = np.asarray(scene_idx, np.int64)
    B = len(scene_idx)
    rollout_idx = np.asarray(rollout_idx, np.int64)
    shards = shard_envs(scene_idx, clips_per_task, scene.num_steps)
    if remote is None:
        planner, provider = local
        parts = [rollout_shard(scene, planner, provider, env_cfg, scene_idx[e], rollout_idx[e], select, seed)
                 for e in shards]
    else:
        backend, dataset_path, spec = remote
        ids = tuple(c.clip_id for c in scene.clips)
        tup = lambda a: tuple(int(x) for x in a)  # noqa: E731 - plain ints travel small and hash
        tasks = [CollectTask(dataset_path, ids, tup(scene_idx[e]), tup(rollout_idx[e]), spec, select, env_cfg,
                             int(seed)) for e in shards]
        parts = backend.map(run_collect_task, tasks)
    return merge_results(parts, shards, B, int(scene.num_steps.max()))
