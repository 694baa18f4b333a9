"""Supervised samples from logged clips: (clip, step) observations made by BEV-Warp.

Used by pretraining (with pose-perturbation augmentation) and by open-loop evaluation
(at the logged pose). Each draw rasterises the reference rasters of the drawn steps (around
the logged ego pose, :func:`rad2cli.sim.raster.rasterize_samples`) and warps them to the
(possibly perturbed) ego pose, exactly as the closed-loop simulator does. Nothing is cached
unless asked (``build_samples(..., cache=True)``): a raster is ~131 kB, so 36k cached
samples took 4.7 GB, while drawing one costs about half a millisecond.

:class:`SampleSource` streams the samples of many clips: it indexes them once (clip,
step), then loads clips from the dataset a chunk at a time, keeping at most two chunks in
memory, so memory does not grow with the dataset. :func:`chunked_order` is the epoch
order it is made for: clips shuffled into chunks, samples shuffled within each chunk.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch

from rad2cli.errors import Rad2InputError
from rad2cli.events import Events, emit
from rad2cli.geometry import to_local, to_world, wrap_angle
from rad2cli.sim.bev_codec import decode, to_planar
from rad2cli.sim.observation import build_observation, logged_future
from rad2cli.sim.raster import rasterize_samples, rasterize_steps
from rad2cli.sim.scene import SceneBatch, ego_motion_from_log, pack_scenes
from rad2cli.sim.types import BEVConfig, Observation, ObsConfig, PlanConfig
from rad2cli.sim.warp import relative_transform, warp


@dataclass(frozen=True)
class AugmentConfig:
    """Pose perturbation: the ego is displaced, the view warped, the target bends back."""

    prob: float = 0.5
    """Fraction of training draws that are perturbed."""
    lateral_m: float = 1.5
    """Lateral offset drawn uniformly in ±this (m)."""
    longitudinal_m: float = 1.0
    """Longitudinal offset drawn uniformly in ±this (m)."""
    yaw_rad: float = 0.14
    """Heading offset drawn uniformly in ±this (rad, ≈ 8°)."""
    recover_s: float = 2.0
    """The target returns to the logged path linearly over this time (s)."""


@dataclass
class SampleSet:
    """Sampled steps of a set of clips.

    scene_idx, step: (N,) sample locations; bev: (N, P, H, W, 4) uint8 reference rasters
    around the logged ego pose at each sample, in the warp's planar layout, or None (the
    default): rasterised when drawn.
    """

    scene: SceneBatch
    scene_idx: np.ndarray
    step: np.ndarray
    bev: np.ndarray | None
    bev_cfg: BEVConfig
    obs_cfg: ObsConfig
    plan: PlanConfig

    prepared: dict = field(default_factory=dict, repr=False)
    """Clip index -> :class:`~rad2cli.sim.raster.ClipMap` of clips drawn so far (a batch
    draws about one step per clip, so the per-clip preparation is kept)."""

    def __len__(self) -> int:
        return len(self.step)

    def reference(self, idx: np.ndarray) -> np.ndarray:
        """(B, P, H, W, 4) planar uint8 reference rasters of samples idx (B,)."""
        idx = np.asarray(idx, np.int64)
        if self.bev is not None:
            return self.bev[idx]
        return reference_rasters(self.scene, self.scene_idx[idx], self.step[idx], self.bev_cfg,
                                 prepared=self.prepared)


def reference_rasters(scene: SceneBatch, scene_idx: np.ndarray, step: np.ndarray, cfg: BEVConfig,
                      threads: int = 1, prepared: dict | None = None) -> np.ndarray:
    """(B, P, H, W, 4) planar uint8 rasters around the logged ego pose at (scene_idx, step)
    (B,) each, all rasterised in one call (:func:`~rad2cli.sim.raster.rasterize_samples`).
    ``prepared``: a dict clip index -> ClipMap, read and filled (reuse it across calls)."""
    scene_idx, step = np.asarray(scene_idx, np.int64), np.asarray(step, np.int64)
    bev = rasterize_samples(scene, scene_idx, step, scene.ego_log[scene_idx, step], cfg, threads=threads,
                            prepared=prepared)
    return to_planar(bev)


def sample_steps(scene: SceneBatch, every: int, plan: PlanConfig = PlanConfig(), min_future: int = 1) -> list[np.ndarray]:
    """Per clip of ``scene``, the sampled steps: every ``every``-th step with the ego
    observed and at least ``min_future`` logged future waypoints."""
    if every < 1:
        raise Rad2InputError("sample spacing must be at least 1 step", field="sample_every")
    per_wp = int(round(plan.waypoint_dt_s / scene.dt))
    out = []
    for s in range(scene.num_clips):
        steps = np.arange(0, int(scene.num_steps[s]) - min_future * per_wp, every)
        out.append(steps[scene.ego_valid[s, steps]])
    return out


def build_samples(clips, every: int, *, bev_cfg: BEVConfig = BEVConfig(), obs_cfg: ObsConfig = ObsConfig(),
                  plan: PlanConfig = PlanConfig(), min_future: int = 1, cache: bool = False,
                  on_event: Events | None = None) -> SampleSet:
    """Every ``every``-th step of each clip with at least ``min_future`` logged future waypoints.

    ``cache``: rasterise every sample's reference now and keep it (131 kB a sample at the
    defaults); otherwise draws rasterise what they need. ``on_event`` gets "advance"
    {"n": 1} per clip cached (rad2cli.events).
    """
    scene = pack_scenes(clips)
    chosen = sample_steps(scene, every, plan, min_future)
    n = sum(len(c) for c in chosen)
    if n == 0:
        raise Rad2InputError("no usable steps: clips are too short for a single future waypoint", field="clips")
    s_all = np.repeat(np.arange(scene.num_clips), [len(c) for c in chosen])
    t_all = np.concatenate(chosen)
    ss = SampleSet(scene, s_all, t_all, None, bev_cfg, obs_cfg, plan)
    if cache:
        # one preallocated array: concatenating per-clip pieces would briefly need twice the memory
        bev, lo = None, 0
        for s, steps in enumerate(chosen):
            if len(steps):
                piece = to_planar(rasterize_steps(scene, s, steps, scene.ego_log[s, steps], bev_cfg))
                if bev is None:
                    bev = np.empty((n,) + piece.shape[1:], piece.dtype)
                bev[lo:lo + len(steps)] = piece
                lo += len(steps)
            emit(on_event, "advance", n=1)
        ss.bev = bev
    return ss


def draw(ss: SampleSet, idx: np.ndarray, rng: np.random.Generator | None = None,
         aug: AugmentConfig | None = None) -> tuple[Observation, torch.Tensor, torch.Tensor, np.ndarray]:
    """Observations, targets (B, Tp, 2), target masks (B, Tp) and ego poses (B, 3) world.

    With ``aug`` (and ``rng``), a random share of samples is displaced; the observation is
    the reference raster warped to the displaced pose and the target is the logged future
    bending back to the logged path within ``aug.recover_s``.
    """
    idx = np.asarray(idx, np.int64)
    sc = ss.scene
    s, t = ss.scene_idx[idx], ss.step[idx]
    log_pose = sc.ego_log[s, t]
    pose = log_pose.copy()
    B = len(idx)
    offset = np.zeros((B, 2))
    if aug is not None and rng is not None:
        on = rng.random(B) < aug.prob
        lat = rng.uniform(-aug.lateral_m, aug.lateral_m, B) * on
        lon = rng.uniform(-aug.longitudinal_m, aug.longitudinal_m, B) * on
        dyaw = rng.uniform(-aug.yaw_rad, aug.yaw_rad, B) * on
        c, sn = np.cos(log_pose[:, 2]), np.sin(log_pose[:, 2])
        offset = np.stack([c * lon - sn * lat, sn * lon + c * lat], -1)
        pose[:, :2] += offset
        pose[:, 2] = wrap_angle(pose[:, 2] + dyaw)
    ref = ss.reference(idx)
    T_rel = relative_transform(pose, log_pose)
    bev = warp(ref, T_rel, ss.bev_cfg)
    feats = decode(bev, tuple(ss.bev_cfg.channels))
    obs = build_observation(sc, s, t, pose, ego_motion_from_log(sc, s, t), feats, ss.obs_cfg)
    fut, mask = logged_future(sc, s, t, log_pose, ss.plan)
    world = to_world(fut.numpy().astype(np.float64), log_pose)
    if np.any(offset):
        tk = ss.plan.waypoint_dt_s * np.arange(1, ss.plan.num_waypoints + 1)
        w = np.clip(1.0 - tk / (aug.recover_s if aug is not None else 1.0), 0.0, 1.0)
        world = world + offset[:, None, :] * w[None, :, None]
    target = torch.from_numpy(to_local(world, pose).astype(np.float32))
    return obs, target, mask, pose


# ---------------------------------------------------------------------------------------
# Streaming many clips


def chunked_order(clip_of_sample: np.ndarray, num_clips: int, chunk_clips: int,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """An epoch's sample order: clips shuffled and cut into chunks of ``chunk_clips``, the
    chunks' samples shuffled within each chunk. Returns (order (N,) sample indices,
    chunk (num_clips,) chunk number of each clip). Each chunk's samples are contiguous in
    the order, so a batch no larger than a chunk's samples spans at most two chunks (what
    :class:`SampleSource` holds; smaller chunks stay correct, they are just re-read)."""
    perm = rng.permutation(num_clips)
    chunk = np.empty(num_clips, np.int64)
    chunk[perm] = np.arange(num_clips) // max(int(chunk_clips), 1)
    of_sample = chunk[clip_of_sample]
    pieces = []
    for c in range(int(chunk.max()) + 1 if num_clips else 0):
        members = np.flatnonzero(of_sample == c)
        pieces.append(members[rng.permutation(len(members))])
    return (np.concatenate(pieces) if pieces else np.zeros(0, np.int64)), chunk


def fixed_chunks(num_clips: int, chunk_clips: int) -> np.ndarray:
    """(num_clips,) chunk number of each clip for clips taken in order."""
    return np.arange(num_clips) // max(int(chunk_clips), 1)


class SampleSource:
    """The samples of clips ``clip_ids``, loaded ``chunk_clips`` clips at a time.

    ``load(ids) -> list[Clip]`` reads clips (e.g. ``Dataset.clips``). The constructor reads
    every clip once, a chunk at a time, to index the samples: ``clip`` (N,) position of
    each sample's clip in ``clip_ids``, ``step`` (N,) its step, ordered by clip then step.
    :meth:`draw` takes global sample indices and a chunk assignment of the clips
    (:func:`chunked_order`, :func:`fixed_chunks`); it loads the chunks it needs, keeping the
    two most recent. Peak memory: two chunks of clips plus one batch. ``on_event`` gets
    "advance" {"n": clips} per chunk indexed (rad2cli.events).
    """

    def __init__(self, load: Callable[[list[str]], Sequence], clip_ids: Sequence[str], every: int, *,
                 bev_cfg: BEVConfig = BEVConfig(), obs_cfg: ObsConfig = ObsConfig(), plan: PlanConfig = PlanConfig(),
                 chunk_clips: int = 64, min_future: int = 1, on_event: Events | None = None):
        if chunk_clips < 1:
            raise Rad2InputError("chunk_clips must be at least 1", field="chunk_clips")
        self.load, self.clip_ids, self.every = load, list(clip_ids), int(every)
        self.bev_cfg, self.obs_cfg, self.plan = bev_cfg, obs_cfg, plan
        self.chunk_clips, self.min_future = int(chunk_clips), int(min_future)
        clip, step = [], []
        for lo in range(0, len(self.clip_ids), self.chunk_clips):
            scene = pack_scenes(self.load(self.clip_ids[lo:lo + self.chunk_clips]))
            for s, st in enumerate(sample_steps(scene, self.every, plan, self.min_future)):
                clip.append(np.full(len(st), lo + s, np.int64))
                step.append(st.astype(np.int64))
            emit(on_event, "advance", n=min(self.chunk_clips, len(self.clip_ids) - lo))
        self.clip = np.concatenate(clip) if clip else np.zeros(0, np.int64)
        self.step = np.concatenate(step) if step else np.zeros(0, np.int64)
        if len(self.step) == 0:
            raise Rad2InputError("no usable steps: clips are too short for a single future waypoint", field="clips")
        self._loaded: dict[tuple, tuple[SampleSet, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.step)

    @property
    def num_clips(self) -> int:
        return len(self.clip_ids)

    def _chunk_set(self, chunk: np.ndarray, c: int) -> tuple[SampleSet, np.ndarray]:
        """(SampleSet of chunk c's clips, their global sample indices (n,) in its order)."""
        key = (hash(chunk.tobytes()), c)
        hit = self._loaded.pop(key, None)
        if hit is None:
            clips_pos = np.flatnonzero(chunk == c)  # in clip order: samples come out sorted
            scene = pack_scenes(self.load([self.clip_ids[i] for i in clips_pos]))
            local = np.full(self.num_clips, -1, np.int64)
            local[clips_pos] = np.arange(len(clips_pos))
            members = np.flatnonzero(chunk[self.clip] == c)
            ss = SampleSet(scene, local[self.clip[members]], self.step[members], None, self.bev_cfg, self.obs_cfg,
                           self.plan)
            hit = (ss, members)
        self._loaded[key] = hit  # most recent last
        while len(self._loaded) > 2:
            self._loaded.pop(next(iter(self._loaded)))
        return hit

    def draw(self, idx: np.ndarray, chunk: np.ndarray, rng: np.random.Generator | None = None,
             aug: AugmentConfig | None = None) -> tuple[Observation, torch.Tensor, torch.Tensor, np.ndarray]:
        """:func:`draw` of global samples idx (B,), in their order; clips grouped by ``chunk``
        (num_clips,). Samples of one chunk are drawn together (the chunks in order of first
        appearance in idx), so the augmentation's random draws depend only on idx and rng."""
        idx = np.asarray(idx, np.int64)
        of = chunk[self.clip[idx]]
        _, first = np.unique(of, return_index=True)
        parts, where = [], []
        for c in of[np.sort(first)].tolist():
            sel = np.flatnonzero(of == c)
            ss, members = self._chunk_set(chunk, c)
            parts.append(draw(ss, np.searchsorted(members, idx[sel]), rng, aug))
            where.append(sel)
        if len(parts) == 1:
            return parts[0]
        back = np.argsort(np.concatenate(where), kind="stable")
        obs = Observation.cat([p[0] for p in parts]).index(torch.from_numpy(back))
        target = torch.cat([p[1] for p in parts])[back]
        mask = torch.cat([p[2] for p in parts])[back]
        pose = np.concatenate([p[3] for p in parts])[back]
        return obs, target, mask, pose
