"""The supervised-scorer baseline: a discriminator trained to predict a rule-based score.

This is how selectors are often trained without closed-loop RL (DiffusionDriveV2-style):
each candidate of a decision gets an open-loop score against the log, and D learns it by
binary cross-entropy. The rule (like the PDM-style planner's scoring):

    score = no_collision · (0.6 · progress + 0.4 · ttc_ok)

- no_collision: the candidate's box (heading from its path) overlaps no valid logged
  agent box at any waypoint time;
- ttc_ok: nor does the box pushed 1 s further along its own heading at its speed;
- progress: travel over the horizon / the expert's logged travel over it, capped at 1
  (1 when the expert stands still).

Same architecture and initialisation as the RL discriminator, same train clips, so a gap
between the two is what closed-loop RL adds.
"""

from __future__ import annotations

import numpy as np
import torch

from rad2cli.geometry import to_world
from rad2cli.rl.ogo import horizon_travel
from rad2cli.sim.collision import boxes_overlap
from rad2cli.sim.metrics import path_headings
from rad2cli.sim.observation import logged_future


def rule_scores(scene, scene_idx, step, pose, candidates, plan) -> np.ndarray:
    """Scores (D, M) in [0, 1] of candidates (D, M, Tp, 2) (ego frame at ``pose`` (D, 3))."""
    cand = np.asarray(candidates, np.float64)
    D, M, Tp, _ = cand.shape
    s = np.asarray(scene_idx, np.int64)
    t = np.asarray(step, np.int64)
    per_wp = int(round(plan.waypoint_dt_s / scene.dt))
    fut = np.minimum(t[:, None] + per_wp * np.arange(1, Tp + 1)[None], scene.num_steps[s][:, None] - 1)  # (D, Tp)
    ap = np.swapaxes(scene.agent_pose[s[:, None], :, fut], 1, 2)  # (D, N, Tp, 3)
    av = np.swapaxes(scene.agent_valid[s[:, None], :, fut], 1, 2)
    size = scene.agent_size[s]
    abox = np.concatenate([ap, np.broadcast_to(size[:, :, None, :], ap.shape[:3] + (2,))], -1)  # (D, N, Tp, 5)
    world = to_world(cand.reshape(D, M * Tp, 2), pose).reshape(D, M, Tp, 2)
    start = np.repeat(pose, M, 0)
    head = path_headings(world.reshape(D * M, Tp, 2), start).reshape(D, M, Tp)
    esize = scene.ego_size[s]
    ebox = np.concatenate([world, head[..., None], np.broadcast_to(esize[:, None, None, :], (D, M, Tp, 2))], -1)
    hit = (boxes_overlap(ebox[:, :, None], abox[:, None]) & av[:, None]).any((2, 3))  # (D, M)
    step_len = np.linalg.norm(np.diff(np.concatenate([np.broadcast_to(pose[:, None, None, :2], (D, M, 1, 2)), world],
                                                     2), axis=2), axis=-1)  # (D, M, Tp)
    speed = step_len / plan.waypoint_dt_s
    ahead = ebox.copy()
    ahead[..., 0] += speed * np.cos(head)
    ahead[..., 1] += speed * np.sin(head)
    risk = (boxes_overlap(ahead[:, :, None], abox[:, None]) & av[:, None]).any((2, 3))
    travel = step_len.sum(-1)
    exp_traj, exp_mask = logged_future(scene, s, t, pose, plan)
    exp_travel = horizon_travel(exp_traj.numpy(), exp_mask.numpy())
    prog = np.where(exp_travel[:, None] > 0.5, np.minimum(travel / np.maximum(exp_travel[:, None], 1e-6), 1.0), 1.0)
    return (~hit) * (0.6 * prog + 0.4 * (~risk))


def train_scorer(disc, observe, log, labels: np.ndarray, steps: int, lr: float, rng: np.random.Generator,
                 batch: int = 16) -> list[float]:
    """Fit ``disc`` to ``labels`` (D, M) of the decisions in ``log`` (BCE over all M
    candidates); ``observe(rows)`` re-creates the observations of decisions ``rows``.
    Returns the loss per step."""
    opt = torch.optim.AdamW(disc.parameters(), lr=lr, weight_decay=1e-4)
    y_all = torch.from_numpy(labels.astype(np.float32))
    cand = torch.from_numpy(log.candidates)
    losses = []
    disc.train()
    for _ in range(steps):
        rows = np.sort(rng.choice(len(log), size=min(batch, len(log)), replace=False))
        obs = observe(rows)
        logit = disc.logits(obs, cand[rows])
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logit, y_all[rows])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(disc.parameters(), 1.0)
        opt.step()
        losses.append(float(loss.detach()))
    disc.eval()
    return losses
