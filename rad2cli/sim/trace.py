"""What a simulated rollout leaves behind for inspection (one environment, T steps).

Produced by the environment's recorder for a sample of environments, consumed by the
Rerun logger (``rad2cli.viz``). Plain numpy so the viewer never imports the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rad2cli.data.clip import MapElement
from rad2cli.sim.types import BEVConfig


@dataclass
class RolloutTrace:
    """One rollout. T simulated steps, N agents, M candidates of Tp waypoints.

    ego_pose:    (T, 3) simulated ego pose (world x, y, yaw)
    ego_log:     (T, 3) logged ego pose
    ego_size:    (2,) length, width (m)
    agent_pose:  (N, T, 3); agent_size (N, 2); agent_valid (N, T); agent_kind (N,) str
    candidates:  (T, M, Tp, 2) world-frame candidates, NaN at steps with no decision
    scores:      (T, M) planner scores, NaN at steps with no decision
    chosen:      (T,) index of the chosen candidate, -1 at latched (no-decision) steps
    ttc:         (T,) time-to-collision (s, capped at T_max)
    progress:    (T,) progress along the route since the start (m)
    bev_ref:     (T, C, H, W) reference features, or (K, C, H, W) for the K steps of
                 ``bev_mask``, or None
    bev_warped:  warped features the planner saw, shaped like ``bev_ref``, or None
    bev_mask:    (T,) bool, steps whose BEVs were recorded (None: all)
    events:      (step, text) pairs: collisions, off-road, end of rollout
    """

    clip_id: str
    scenario: str
    dt: float
    rollout: int
    ego_pose: np.ndarray
    ego_log: np.ndarray
    ego_size: np.ndarray
    agent_pose: np.ndarray
    agent_size: np.ndarray
    agent_valid: np.ndarray
    agent_kind: np.ndarray
    map: tuple[MapElement, ...]
    candidates: np.ndarray
    scores: np.ndarray
    chosen: np.ndarray
    ttc: np.ndarray
    progress: np.ndarray
    bev_ref: np.ndarray | None = None
    bev_warped: np.ndarray | None = None
    bev_config: BEVConfig = field(default_factory=BEVConfig)
    events: list[tuple[int, str]] = field(default_factory=list)
    bev_mask: np.ndarray | None = None
