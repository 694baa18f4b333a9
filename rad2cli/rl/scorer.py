"""The supervised-scorer baseline: a discriminator trained to predict a rule-based score.

This is how selectors are often trained without closed-loop RL (DiffusionDriveV2-style):
each candidate of a decision gets an open-loop score against the log, and D learns it by
binary cross-entropy. The rule (like the PDM-style planner's scoring), against the other
agents' logged futures (``rule_labels`` "log", privileged) or the agents observed at the
decision extrapolated at constant velocity ("cv"):

    score = no_collision · (0.6 · progress + 0.4 · ttc_ok)

- no_collision: the candidate's box (heading from its path) overlaps no valid logged
  agent box at any waypoint time;
- ttc_ok: nor does the box pushed 1 s further along its own heading at its speed;
- progress: travel over the horizon / the expert's logged travel over it, capped at 1
  (1 when the expert stands still);
- with ``off_road`` "fail" (``RLConfig.off_road``) a candidate that leaves the drivable
  area at any waypoint scores 0 as well, as the PDM planner vetoes it (unless the ego is
  off the road already: then no candidate is vetoed for it).

Same architecture and initialisation as the RL discriminator, same train clips, so a gap
between the two is what closed-loop RL adds.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from rad2cli.geometry import to_world
from rad2cli.rl.ogo import horizon_travel
from rad2cli.sim.collision import boxes_overlap
from rad2cli.sim.metrics import path_headings
from rad2cli.sim.observation import logged_future


def logged_agent_boxes(scene, scene_idx, step, plan) -> tuple[np.ndarray, np.ndarray]:
    """The logged agents at the D decisions' Tp waypoint times: world boxes (D, N, Tp, 5)
    (x, y, yaw, length, width) and valid (D, N, Tp) — the privileged teacher's view."""
    s = np.asarray(scene_idx, np.int64)
    t = np.asarray(step, np.int64)
    Tp = plan.num_waypoints
    per_wp = int(round(plan.waypoint_dt_s / scene.dt))
    fut = np.minimum(t[:, None] + per_wp * np.arange(1, Tp + 1)[None], scene.num_steps[s][:, None] - 1)  # (D, Tp)
    ap = np.swapaxes(scene.agent_pose[s[:, None], :, fut], 1, 2)  # (D, N, Tp, 3)
    av = np.swapaxes(scene.agent_valid[s[:, None], :, fut], 1, 2)
    size = scene.agent_size[s]
    return np.concatenate([ap, np.broadcast_to(size[:, :, None, :], ap.shape[:3] + (2,))], -1), av


def cv_agent_boxes(agents, agent_mask, pose, plan) -> tuple[np.ndarray, np.ndarray]:
    """The agents a decision observes (features (D, Na, Th, 8) per ``AGENT_FEATURES``, ego
    frame at ``pose`` (D, 3); mask (D, Na, Th), last index = now) extrapolated at constant
    velocity and heading to the Tp waypoint times: world boxes (D, Na, Tp, 5) and valid
    (D, Na, Tp) (the agents observed now). Uses nothing the planner does not see."""
    a = np.asarray(agents, np.float64)[:, :, -1]  # (D, Na, 8) now
    valid = np.asarray(agent_mask, bool)[:, :, -1]
    pose = np.asarray(pose, np.float64)
    D, Na = valid.shape
    Tp = plan.num_waypoints
    t = plan.waypoint_dt_s * np.arange(1, Tp + 1)  # (Tp,)
    xy = a[:, :, None, :2] + a[:, :, None, 4:6] * t[None, None, :, None]  # (D, Na, Tp, 2) ego frame
    world = to_world(xy.reshape(D, Na * Tp, 2), pose).reshape(D, Na, Tp, 2)
    yaw = np.arctan2(a[..., 3], a[..., 2]) + pose[:, None, 2]
    box = np.concatenate([world, np.broadcast_to(yaw[:, :, None, None], (D, Na, Tp, 1)),
                          np.broadcast_to(a[:, :, None, 6:8], (D, Na, Tp, 2))], -1)
    return box, np.broadcast_to(valid[:, :, None], (D, Na, Tp)).copy()


def rule_scores(scene, scene_idx, step, pose, candidates, plan, agent_boxes=None,
                off_road: str = "ignore") -> np.ndarray:
    """Scores (D, M) in [0, 1] of candidates (D, M, Tp, 2) (ego frame at ``pose`` (D, 3)).
    ``agent_boxes``: (boxes (D, N, Tp, 5), valid (D, N, Tp)) the rule checks against
    (default :func:`logged_agent_boxes`, the logged futures); ``off_road`` "fail": a
    candidate leaving the drivable area scores 0."""
    cand = np.asarray(candidates, np.float64)
    D, M, Tp, _ = cand.shape
    s = np.asarray(scene_idx, np.int64)
    t = np.asarray(step, np.int64)
    abox, av = logged_agent_boxes(scene, s, t, plan) if agent_boxes is None else agent_boxes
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
    score = (~hit) * (0.6 * prog + 0.4 * (~risk))
    if off_road == "fail":
        score = score * scene.paths_on_drivable(s, np.asarray(pose)[:, :2], world)
    return score


def decision_labels(scene, data, plan, obs_cfg, source: str = "log", off_road: str = "ignore") -> np.ndarray:
    """Rule labels (D, M) of decisions ``data`` (a mapping with scene_idx, step, pose,
    candidates and, from reactive rollouts, agent_feats / agent_mask): against the logged
    futures (``source`` "log") or the agents each decision observed, at constant velocity
    ("cv"; where the decisions did not record their agent inputs, the logged agents at
    the decision are observed as the planner saw them); ``off_road``: see :func:`rule_scores`."""
    args = (scene, data["scene_idx"], data["step"], data["pose"], data["candidates"], plan)
    if source == "log":
        return rule_scores(*args, off_road=off_road)
    if data.get("agent_feats") is not None:
        feats, mask = data["agent_feats"], data["agent_mask"]
    else:
        from rad2cli.sim.observation import agent_features

        feats, _, mask = agent_features(scene, np.asarray(data["scene_idx"], np.int64), np.asarray(data["step"], np.int64),
                                        np.asarray(data["pose"], np.float64), obs_cfg)
    return rule_scores(*args, agent_boxes=cv_agent_boxes(feats, mask, data["pose"], plan), off_road=off_road)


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


SCORER_FIELDS = ("h_reuse", "candidates", "sample_steps", "agents", "disc_pairwise", "scorer_clips", "scorer_steps",
                 "scorer_lr", "scorer_batch")
"""RLConfig fields the supervised scorer depends on (its rollouts and training; the label
source ``RLConfig.labels`` enters the key where it is not the logged futures, and
``RLConfig.off_road`` where it is not "ignore")."""


def scorer_settings(cfg) -> dict:
    """The settings of ``cfg`` (an RLConfig) the supervised scorer depends on: the D it is
    fitted from and the :data:`SCORER_FIELDS`, plus the label source, D's encoder and the
    off-road rule where they are not their defaults (so keys made before those choices
    existed stay valid). Two configs with equal settings train the same scorer from the
    same generator, dataset, train clips and seed."""
    # the scorer is fitted from the untrained D: the generator's head with --disc-init head, else a seeded random init
    spec = {"from": "head" if cfg.disc_init == "head" else "random", **{k: getattr(cfg, k) for k in SCORER_FIELDS}}
    if cfg.labels != "log":
        spec["labels"] = cfg.labels
    if cfg.disc_encoder != "own":
        spec["disc_encoder"] = cfg.disc_encoder
    if cfg.off_road != "ignore":  # the labels veto off-road candidates
        spec["off_road"] = cfg.off_road
    return spec


def scorer_key(generator_ckpt, dataset_ref: str, train_ids: list[str], cfg, seed: int) -> str:
    """Hash of everything the supervised scorer depends on: the generator checkpoint (its
    bytes' hash), the dataset version, the train clips in order, the seed, the package
    version and :func:`scorer_settings` of ``cfg``."""
    import hashlib

    from rad2cli import __version__

    h = hashlib.sha256()
    with open(generator_ckpt, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    spec = {"generator": h.hexdigest(), "dataset": dataset_ref, "train": list(train_ids), "seed": int(seed),
            "version": __version__, **scorer_settings(cfg)}
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:16]


def find_scorer(key: str):
    """(run id, scorer checkpoint) of the newest rl run, finished or not, that saved a scorer of ``key``."""
    from rad2cli.tracking.runs import list_runs

    found = None
    for info in list_runs(command="rl"):
        p = Path(info["path"]) / "checkpoints" / "scorer.safetensors"
        if (info.get("config") or {}).get("scorer_key") == key and p.is_file():
            found = (info["id"], p)
    return found
