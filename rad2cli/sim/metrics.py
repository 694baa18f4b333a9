"""Closed-loop and open-loop driving metrics (numpy, pure functions).

Closed loop (paper Sec. 4, "Metrics"), per clip then aggregated over clips:
- CR: fraction of clips with any ego collision; AF-CR: with any at-fault collision.
- Safety@1 / Safety@2: fraction of clips whose minimum TTC over the whole rollout is
  strictly above 1 s / 2 s. A collision step counts as TTC 0. TTC is resolved to the
  simulation step: a reported k·dt means the boxes first meet within ((k−1)·dt, k·dt],
  so a reported 1.0 s is not "above 1 s".
- EP (ego progress ratio ρ): ego progress along the route / expert (logged) progress
  along the route over the same duration. When the expert (nearly) waits (progress
  under ``min_expert_m``), a ratio would explode, so ρ = 1 + (ego − expert) /
  ``min_expert_m``: 1 when the ego matches the expert, 2 when it moves ``min_expert_m``
  more. The two rules meet at expert = ``min_expert_m`` (both give ego / min_expert_m),
  so ρ is continuous. EP-Mean is the plain mean of ρ (per-clip ρ may exceed 1, as in
  the paper); ``EP-Mean-clip`` clips ρ to [0, 1] first; EP@1.0 / EP@0.9: fraction of
  clips with ρ ≥ 1.0 / 0.9.
Open loop (Senna-2 metrics) on predicted trajectories against the log:
- ADE / FDE: mean / final (last valid step) L2 error (m), averaged over samples.
- CR: the predicted ego box (heading from the path direction) overlaps any valid
  logged agent box at the same future time. DCR: the overlap is with a dynamic agent,
  SCR: with a static one; an agent is static when its kind is "static" or its logged
  speed stays below ``static_speed_mps`` over the window, dynamic otherwise. A sample
  counts once, by its first collision (earliest waypoint with an overlap; dynamic when
  any agent it overlaps there is dynamic), so CR = DCR + SCR (paper Tab. 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rad2cli.geometry import project_to_polylines, wrap_angle
from rad2cli.sim.collision import boxes_overlap
from rad2cli.sim.types import AGENT_KINDS


@dataclass(frozen=True)
class MetricInfo:
    """A metric's table entry."""

    name: str
    higher_is_better: bool
    description: str


CLOSED_LOOP_METRICS: tuple[MetricInfo, ...] = (
    MetricInfo("CR", False, "fraction of clips with a collision"),
    MetricInfo("AF-CR", False, "fraction of clips with an at-fault collision"),
    MetricInfo("Safety@1", True, "fraction of clips with min TTC > 1 s"),
    MetricInfo("Safety@2", True, "fraction of clips with min TTC > 2 s"),
    MetricInfo("EP-Mean", True, "mean ego progress ratio (per clip may exceed 1)"),
    MetricInfo("EP-Mean-clip", True, "mean ego progress ratio, each clipped to [0, 1]"),
    MetricInfo("EP@1.0", True, "fraction of clips with progress ratio >= 1.0"),
    MetricInfo("EP@0.9", True, "fraction of clips with progress ratio >= 0.9"),
    MetricInfo("OR", False, "fraction of clips that leave the drivable area"),
)
OPEN_LOOP_METRICS: tuple[MetricInfo, ...] = (
    MetricInfo("ADE", False, "average displacement error (m)"),
    MetricInfo("FDE", False, "final displacement error (m)"),
    MetricInfo("CR", False, "fraction of predictions colliding with a logged agent"),
    MetricInfo("DCR", False, "fraction whose first collision is with a dynamic agent"),
    MetricInfo("SCR", False, "fraction whose first collision is with a static object"),
)
SIGNAL_METRICS: tuple[MetricInfo, ...] = (
    MetricInfo("RLR", False, "fraction of rollouts (of clips with signals) that run a red light"),
    MetricInfo("FSR", False, "fraction of rollouts (of clips with signals) that stand at a green the log drove through"),
)
"""Closed-loop columns only where some clip has traffic signals (:mod:`rad2cli.sim.signals`)."""
METRICS: dict[str, MetricInfo] = {m.name: m for m in CLOSED_LOOP_METRICS + OPEN_LOOP_METRICS + SIGNAL_METRICS}
"""All metrics by name (CR has the same meaning and direction in both tables)."""

_STATIC_KIND = AGENT_KINDS.index("static")


# ---------------------------------------------------------------- progress along a route


def project_to_route(points: np.ndarray, route: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length along each environment's route of points.

    points: (B, Q, 2); route: (B, R, 2) polyline (padding by repeating the last point is
    fine). Returns (arc length (B, Q) m, distance to the route (B, Q) m); exact, see
    :func:`rad2cli.geometry.project_to_polylines`.
    """
    arc, lat = project_to_polylines(points, route)
    return arc, np.abs(lat)


MIN_EXPERT_M = 2.0
"""Below this expert progress (m) the expert counts as waiting (see ``progress_ratio``)."""


def progress_ratio(ego_progress_m: np.ndarray, expert_progress_m: np.ndarray,
                   min_expert_m: float = MIN_EXPERT_M) -> np.ndarray:
    """Ego progress ratio ρ (B,): ego / expert, or 1 + (ego − expert) / ``min_expert_m``
    when the expert moved less than ``min_expert_m`` (see the module docstring)."""
    ego = np.asarray(ego_progress_m, dtype=np.float64)
    exp = np.asarray(expert_progress_m, dtype=np.float64)
    waiting = exp < min_expert_m
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = ego / np.where(waiting, 1.0, exp)
    return np.where(waiting, 1.0 + (ego - exp) / min_expert_m, ratio)


# ---------------------------------------------------------------- closed loop


def clip_outcomes(
    ttc: np.ndarray,
    collided: np.ndarray,
    at_fault: np.ndarray,
    off_road: np.ndarray,
    rho: np.ndarray,
    mask: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Per-rollout summary from per-step events.

    ttc, collided, at_fault, off_road: (B, L) per simulated step (TTC in s, the rest
    bool); mask (B, L): True for real steps (default all). rho: (B,) progress ratio.
    Returns arrays (B,): min_ttc (s; 0 when collided; +inf when no real step),
    collided, at_fault, off_road (any over real steps), rho.
    """
    ttc = np.asarray(ttc, dtype=np.float64)
    m = np.ones(ttc.shape, bool) if mask is None else np.asarray(mask, bool)
    col = np.asarray(collided, bool) & m
    t = np.where(col, 0.0, ttc)
    return {
        "min_ttc": np.where(m, t, np.inf).min(-1),
        "collided": col.any(-1),
        "at_fault": (np.asarray(at_fault, bool) & m).any(-1),
        "off_road": (np.asarray(off_road, bool) & m).any(-1),
        "rho": np.asarray(rho, dtype=np.float64),
    }


def closed_loop_metrics(outcomes: dict[str, np.ndarray]) -> dict[str, float]:
    """Aggregate ``clip_outcomes`` arrays (C clips) into the closed-loop table (names in
    ``CLOSED_LOOP_METRICS``). NaN for an empty set of clips."""
    n = len(outcomes["rho"])
    if n == 0:
        return {m.name: float("nan") for m in CLOSED_LOOP_METRICS}
    rho, min_ttc = outcomes["rho"], outcomes["min_ttc"]
    return {
        "CR": float(np.mean(outcomes["collided"])),
        "AF-CR": float(np.mean(outcomes["at_fault"])),
        "Safety@1": float(np.mean(min_ttc > 1.0)),
        "Safety@2": float(np.mean(min_ttc > 2.0)),
        "EP-Mean": float(np.mean(rho)),
        "EP-Mean-clip": float(np.mean(np.clip(rho, 0.0, 1.0))),
        "EP@1.0": float(np.mean(rho >= 1.0)),
        "EP@0.9": float(np.mean(rho >= 0.9)),
        "OR": float(np.mean(outcomes["off_road"])),
    }


# ---------------------------------------------------------------- open loop


def displacement_errors(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """ADE and FDE per sample (B,) of pred (B, Tp, 2) against gt (B, Tp, 2).

    valid (B, Tp): steps with a logged position. ADE averages over valid steps, FDE is
    the error at the last valid step; NaN for a sample with no valid step.
    """
    err = np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(gt, np.float64), axis=-1)
    v = np.ones(err.shape, bool) if valid is None else np.asarray(valid, bool)
    cnt = v.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ade = np.where(cnt > 0, (err * v).sum(-1) / cnt, np.nan)
    last = v.shape[-1] - 1 - np.argmax(v[:, ::-1], -1)
    fde = np.where(cnt > 0, np.take_along_axis(err, last[:, None], -1)[:, 0], np.nan)
    return ade, fde


def path_headings(traj: np.ndarray, start_pose: np.ndarray | None = None, min_step_m: float = 0.05) -> np.ndarray:
    """Headings (B, Tp) of a trajectory (B, Tp, 2) from its path direction.

    The direction of the segment arriving at each point (from ``start_pose`` (B, 3),
    default the ego-frame origin with yaw 0, for the first point); a segment shorter
    than ``min_step_m`` keeps the previous heading (ultimately the start yaw).
    """
    traj = np.asarray(traj, dtype=np.float64)
    B, Tp = traj.shape[:2]
    start = np.zeros((B, 3)) if start_pose is None else np.asarray(start_pose, dtype=np.float64)
    pts = np.concatenate([start[:, None, :2], traj], 1)
    d = np.diff(pts, axis=1)
    head = np.concatenate([start[:, None, 2], np.arctan2(d[..., 1], d[..., 0])], 1)
    ok = np.concatenate([np.ones((B, 1), bool), np.linalg.norm(d, axis=-1) >= min_step_m], 1)
    idx = np.maximum.accumulate(np.where(ok, np.arange(Tp + 1)[None], 0), axis=1)
    return wrap_angle(np.take_along_axis(head, idx, 1)[:, 1:])


def static_agents(agent_kind: np.ndarray, agent_speed: np.ndarray, agent_valid: np.ndarray, static_speed_mps: float = 0.1) -> np.ndarray:
    """(B, N) bool: kind "static", or logged speed (B, N, T) below ``static_speed_mps``
    at every valid step (B, N, T) of the window."""
    slow = np.where(np.asarray(agent_valid, bool), np.asarray(agent_speed) < static_speed_mps, True).all(-1)
    return (np.asarray(agent_kind) == _STATIC_KIND) | slow


def open_loop_collisions(
    pred: np.ndarray,
    ego_size: np.ndarray,
    agent_boxes: np.ndarray,
    agent_valid: np.ndarray,
    agent_static: np.ndarray,
    start_pose: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Collision flags (B,) of predicted trajectories with the logged agents.

    pred: (B, Tp, 2) predicted ego centres; ego_size (B, 2); agent_boxes (B, N, Tp, 5)
    logged at the same future times, same frame as pred; agent_valid (B, N, Tp);
    agent_static (B, N) (``static_agents``); start_pose (B, 3) for the first heading.
    Returns {"CR", "DCR", "SCR"} bool arrays.
    """
    pred = np.asarray(pred, dtype=np.float64)
    head = path_headings(pred, start_pose)
    size = np.asarray(ego_size, dtype=np.float64)
    Tp = pred.shape[1]
    ego = np.concatenate([pred, head[..., None], np.broadcast_to(size[:, None, :], (len(size), Tp, 2))], -1)
    hit = boxes_overlap(ego[:, None], agent_boxes) & np.asarray(agent_valid, bool)  # (B, N, Tp)
    st = np.asarray(agent_static, bool)
    any_t = hit.any(1)  # (B, Tp)
    cr = any_t.any(-1)
    first = np.argmax(any_t, -1)  # earliest waypoint with an overlap (0 when none)
    at_first = np.take_along_axis(hit, np.broadcast_to(first[:, None, None], hit.shape[:2] + (1,)), 2)[..., 0]
    dyn = cr & (at_first & ~st).any(-1)
    return {"CR": cr, "DCR": dyn, "SCR": cr & ~dyn}


def open_loop_metrics(ade: np.ndarray, fde: np.ndarray, collisions: dict[str, np.ndarray]) -> dict[str, float]:
    """Aggregate per-sample ADE/FDE (NaN samples skipped) and collision flags into the
    open-loop table (names in ``OPEN_LOOP_METRICS``)."""
    mean = lambda x: float(np.nanmean(x)) if np.isfinite(x).any() else float("nan")  # noqa: E731
    out = {"ADE": mean(np.asarray(ade, np.float64)), "FDE": mean(np.asarray(fde, np.float64))}
    for k in ("CR", "DCR", "SCR"):
        c = np.asarray(collisions[k])
        out[k] = float(c.mean()) if c.size else float("nan")
    return out
