"""The decision log of a rollout, and the seeds that make rollouts independent of batching.

Every decision of every environment is kept as a key — where and how it was taken —
never as an observation: :func:`rad2cli.sim.env.observe_at` re-creates the observation
from (scene_idx, step, pose, motion) bit for bit.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, fields

import numpy as np


def clip_key(clip_id: str) -> int:
    """A stable 63-bit integer of a clip id (seed material; same on every machine)."""
    return int.from_bytes(hashlib.sha256(clip_id.encode()).digest()[:8], "little") >> 1


def env_rngs(seed: int, clip_ids, rollouts) -> list[np.random.Generator]:
    """One generator per environment from the seed sequence (seed, clip, rollout index), so
    an environment's draws do not depend on which other environments share its batch."""
    return [np.random.default_rng(np.random.SeedSequence([int(seed), clip_key(c), int(r)]))
            for c, r in zip(clip_ids, rollouts)]


@dataclass
class DecisionLog:
    """D decisions (in the order taken) of B environments; M candidates of Tp waypoints.

    env (D,) environment index; scene_idx (D,) clip in the scene batch; rollout (D,)
    rollout index within the clip's group; step (D,) clip step; pose (D, 3) simulated
    ego pose (world x, y, yaw); motion (D, 3) speed (m/s), acceleration (m/s²), yaw rate
    (rad/s); candidates (D, M, Tp, 2) float32 ego frame (None when not recorded); scores
    (D, M) float32 planner scores; chosen (D,) index executed; prob (D,) probability the
    selection rule gave it; chosen_score (D,) its score; early (D,) True for a decision
    taken early by asynchronous termination. With reactive agents (whose state the log
    cannot replay) also the agent inputs the decision observed: agent_feats (D, Na, Th, 8)
    float32, agent_kind (D, Na), agent_mask (D, Na, Th); None otherwise.
    """

    env: np.ndarray
    scene_idx: np.ndarray
    rollout: np.ndarray
    step: np.ndarray
    pose: np.ndarray
    motion: np.ndarray
    candidates: np.ndarray | None
    scores: np.ndarray
    chosen: np.ndarray
    prob: np.ndarray
    chosen_score: np.ndarray
    early: np.ndarray
    agent_feats: np.ndarray | None = None
    agent_kind: np.ndarray | None = None
    agent_mask: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.env)

    def select(self, rows) -> "DecisionLog":
        """The decisions at ``rows`` (index array or bool mask)."""
        return DecisionLog(**{f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[rows])
                              for f in fields(self)})

    @staticmethod
    def cat(logs: list["DecisionLog"]) -> "DecisionLog":
        """The decisions of ``logs`` in order. An empty log (a rollout part that took no
        decision) is left out: its fields have no shape to join and record no candidates,
        which would drop the candidates of all the others."""
        logs = [lg for lg in logs if lg is not None]
        logs = [lg for lg in logs if len(lg)] or logs[:1]
        out = {}
        for f in fields(DecisionLog):
            parts = [getattr(lg, f.name) for lg in logs]
            out[f.name] = None if any(p is None for p in parts) else np.concatenate(parts)
        return DecisionLog(**out)


class DecisionRecorder:
    """Collects decisions during a rollout; ``log()`` returns the :class:`DecisionLog`."""

    def __init__(self, rollout_of_env: np.ndarray, candidates: bool = True):
        self.rollout_of_env = np.asarray(rollout_of_env, np.int64)
        self.keep_candidates = candidates
        self.parts: list[dict] = []

    def add(self, env, idx, cand, scores, chosen, prob, early, obs=None) -> None:
        """Record the decisions of environments ``idx``; ``obs``: their observation, kept
        (its agent inputs) only where the agents are reactive."""
        idx = np.asarray(idx, np.int64)
        agent = {k: None for k in ("agent_feats", "agent_kind", "agent_mask")}
        if obs is not None and getattr(env.agents, "reactive", False):
            agent = {"agent_feats": obs.agents.numpy().astype(np.float32), "agent_kind": obs.agent_kind.numpy(),
                     "agent_mask": obs.agent_mask.numpy()}
        self.parts.append({
            "env": idx, "scene_idx": env.scene_idx[idx].copy(), "rollout": self.rollout_of_env[idx],
            "step": env.t[idx].copy(), "pose": env.state[idx, :3].copy(), "motion": env.ego_motion(idx),
            "candidates": cand.astype(np.float32) if self.keep_candidates else None,
            "scores": scores.astype(np.float32), "chosen": chosen.astype(np.int64), "prob": prob.astype(np.float64),
            "chosen_score": scores[np.arange(len(idx)), chosen].astype(np.float32), "early": np.asarray(early, bool), **agent,
        })

    def log(self) -> DecisionLog:
        if not self.parts:
            empty = {f.name: np.zeros(0) for f in fields(DecisionLog)}
            for k in ("candidates", "agent_feats", "agent_kind", "agent_mask"):
                empty[k] = None
            return DecisionLog(**empty)
        M = max(p["scores"].shape[1] for p in self.parts)
        if any(p["scores"].shape[1] != M for p in self.parts):
            raise ValueError("a planner changed its candidate count within one rollout")
        out = {}
        for f in fields(DecisionLog):
            vals = [p[f.name] for p in self.parts]
            out[f.name] = None if any(v is None for v in vals) else np.concatenate(vals)
        return DecisionLog(**out)
