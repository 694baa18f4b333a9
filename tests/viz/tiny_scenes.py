"""Hand-built inputs for the Rerun tests (a 20-step clip and a 20-step rollout trace) and a
reader of one entity's column in a recording; shared by ``tests/viz/`` and ``tests/cli/test_view.py``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader

from rad2cli.data.clip import Clip, MapElement

STEPS = 20
M = 4
TP = 8
BEV_SHAPE = (8, 32, 32)


def small_clip(clip_id: str = "c0", steps: int = STEPS) -> Clip:
    """Ego + lead vehicle + a pedestrian (invalid for its first 5 steps) on a straight road."""
    t = np.arange(steps) * 0.1
    x = np.stack([10.0 * t, 30.0 + 8.0 * t, np.full(steps, 40.0)])
    y = np.stack([np.zeros(steps), np.zeros(steps), 8.0 - 1.0 * t])
    valid = np.ones_like(x, dtype=bool)
    valid[2, :5] = False
    xs = np.linspace(-20, 120, 29)
    elems = (
        MapElement("lane0", "lane_center", xs, np.zeros_like(xs)),
        MapElement("b0", "lane_boundary", xs, np.full_like(xs, -1.75)),
        MapElement("b1", "lane_boundary", xs, np.full_like(xs, 1.75)),
        MapElement("route", "route", xs[4:], np.zeros_like(xs[4:])),
        MapElement("road", "drivable_area", np.array([-20, 120, 120, -20.0]), np.array([-1.75, -1.75, 5.25, 5.25])),
    )
    return Clip(
        clip_id=clip_id, source="test", scenario="unknown", dt=0.1, ego_track_id="ego",
        track_ids=np.array(["ego", "lead", "ped"], dtype=object),
        kinds=np.array(["vehicle", "vehicle", "pedestrian"], dtype=object),
        x=x, y=y, yaw=np.zeros_like(x), vx=np.stack([np.full(steps, 10.0), np.full(steps, 8.0), np.zeros(steps)]),
        vy=np.zeros_like(x), length=np.stack([np.full(steps, 4.5)] * 2 + [np.full(steps, 0.6)]),
        width=np.stack([np.full(steps, 2.0)] * 2 + [np.full(steps, 0.6)]), valid=valid, map=elems,
    )


def small_trace(clip_id: str = "c0", rollout: int = 0, steps: int = STEPS, m: int = M, tp: int = TP,
                bev_shape: tuple[int, int, int] = BEV_SHAPE, decision_every: int = 5, seed: int = 0):
    """A RolloutTrace with decisions every ``decision_every`` steps, uint8 BEVs (C, H, W)."""
    from rad2cli.sim.trace import RolloutTrace
    from rad2cli.sim.types import BEVConfig

    rng = np.random.default_rng(seed)
    clip = small_clip(clip_id, steps)
    c, h, w = bev_shape
    cfg = BEVConfig(resolution_m=0.5, height_px=h, width_px=w, ego_row_px=0.75 * h, ego_col_px=w / 2)
    t = np.arange(steps) * clip.dt
    ego_pose = np.stack([9.0 * t, 0.1 * np.sin(t), np.zeros(steps)], axis=1)
    ego_log = np.stack([clip.x[0], clip.y[0], clip.yaw[0]], axis=1)
    agent_pose = np.stack([clip.x[1:], clip.y[1:], clip.yaw[1:]], axis=-1)  # (2, T, 3)
    candidates = np.full((steps, m, tp, 2), np.nan)
    scores = np.full((steps, m), np.nan)
    chosen = np.full(steps, -1)
    for k in range(0, steps, decision_every):
        horizon = np.arange(1, tp + 1) * 0.5
        for j in range(m):
            candidates[k, j, :, 0] = ego_pose[k, 0] + (6.0 + 2.0 * j) * horizon
            candidates[k, j, :, 1] = ego_pose[k, 1] + (j - m / 2) * 0.3 * horizon
        scores[k] = rng.uniform(0, 1, m)
        chosen[k] = int(np.argmax(scores[k]))
    bev = np.zeros((steps, c, h, w), dtype=np.uint8)
    bev[:, 0, :, w // 4: 3 * w // 4] = 255  # drivable
    bev[:, 2, :, w // 2] = 255  # lane centre
    bev[:, 4, h // 4: h // 4 + 4, w // 2 - 2: w // 2 + 2] = 255  # a vehicle ahead
    bev[:, 6:] = 128  # zero velocity
    warped = np.roll(bev, 1, axis=-1)
    return RolloutTrace(
        clip_id=clip_id, scenario="unknown", dt=clip.dt, rollout=rollout, ego_pose=ego_pose, ego_log=ego_log,
        ego_size=np.array([4.5, 2.0]), agent_pose=agent_pose, agent_size=np.array([[4.5, 2.0], [0.6, 0.6]]),
        agent_valid=clip.valid[1:], agent_kind=clip.kinds[1:], map=clip.map, candidates=candidates,
        scores=scores, chosen=chosen, ttc=np.minimum(10.0, 5.0 + t), progress=9.0 * t,
        bev_ref=bev, bev_warped=warped, bev_config=cfg,
        events=[(12, "collision with lead"), (19, "end of rollout")],
    )


def column(rrd: Path, entity: str, component: str) -> list:
    """All temporal values of ``component`` (a column-name substring) of ``entity``, row order."""
    values = []
    for ch in RrdReader(rrd).stream().to_chunks():
        if ch.entity_path.lstrip("/") != entity or ch.is_static:
            continue
        batch = ch.to_record_batch()
        names = [n for n in batch.schema.names if component in n]
        assert names, f"{component} not in {batch.schema.names}"
        values += batch.column(names[0]).to_pylist()
    return values
