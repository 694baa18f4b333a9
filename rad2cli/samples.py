"""Supervised samples from logged clips: (clip, step) observations made by BEV-Warp.

Used by pretraining (with pose-perturbation augmentation) and by open-loop evaluation
(at the logged pose). Reference rasters of the sampled steps are rasterised once and
kept in memory (uint8, ~131 kB per step at the defaults); each draw warps them to the
(possibly perturbed) ego pose, exactly as the closed-loop simulator does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from rad2cli.errors import Rad2InputError
from rad2cli.geometry import to_local, to_world, wrap_angle
from rad2cli.sim.bev import decode, rasterize_steps, to_planar
from rad2cli.sim.observation import build_observation, logged_future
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
    """Sampled steps of a set of clips, with their reference rasters.

    scene_idx, step: (N,) sample locations; bev: (N, P, H, W, 4) uint8 reference rasters
    around the logged ego pose at each sample, in the warp's planar layout.
    """

    scene: SceneBatch
    scene_idx: np.ndarray
    step: np.ndarray
    bev: np.ndarray
    bev_cfg: BEVConfig
    obs_cfg: ObsConfig
    plan: PlanConfig

    def __len__(self) -> int:
        return len(self.step)


def build_samples(clips, every: int, *, bev_cfg: BEVConfig = BEVConfig(), obs_cfg: ObsConfig = ObsConfig(),
                  plan: PlanConfig = PlanConfig(), min_future: int = 1, on_clip=None) -> SampleSet:
    """Every ``every``-th step of each clip with at least ``min_future`` logged future waypoints."""
    if every < 1:
        raise Rad2InputError("sample spacing must be at least 1 step", field="sample_every")
    scene = pack_scenes(clips)
    per_wp = int(round(plan.waypoint_dt_s / scene.dt))
    chosen = []
    for s in range(scene.num_clips):
        steps = np.arange(0, int(scene.num_steps[s]) - min_future * per_wp, every)
        chosen.append(steps[scene.ego_valid[s, steps]])
    n = sum(len(c) for c in chosen)
    if n == 0:
        raise Rad2InputError("no usable steps: clips are too short for a single future waypoint", field="clips")
    # one preallocated array: concatenating per-clip pieces would briefly need twice the memory
    bev = None
    s_all = np.repeat(np.arange(scene.num_clips), [len(c) for c in chosen])
    t_all = np.concatenate(chosen)
    lo = 0
    for s, steps in enumerate(chosen):
        if len(steps):
            piece = to_planar(rasterize_steps(scene, s, steps, scene.ego_log[s, steps], bev_cfg))
            if bev is None:
                bev = np.empty((n,) + piece.shape[1:], piece.dtype)
            bev[lo:lo + len(steps)] = piece
            lo += len(steps)
        if on_clip is not None:
            on_clip(s)
    return SampleSet(scene, s_all, t_all, bev, bev_cfg, obs_cfg, plan)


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
    ref = ss.bev[idx]
    M = relative_transform(pose, log_pose)
    bev = warp(ref, M, ss.bev_cfg)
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
