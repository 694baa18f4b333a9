"""Oriented-box collision, at-fault attribution and time-to-collision (numpy, batched; the
TTC's first-overlap search is compiled, :mod:`rad2cli.sim.ttc_kernel`).

A box is ``(..., 5)``: centre x (m), centre y (m), yaw (rad), length (m), width (m), in
the world frame. Boxes that touch (share an edge or a corner) count as overlapping; a
box with a NaN field overlaps nothing (NaN padding is safe).
"""

from __future__ import annotations

import numpy as np

from rad2cli.sim.ttc_kernel import first_overlaps


def _trig(boxes: np.ndarray):
    """cos, sin and half extents of boxes (..., 5), at the boxes' own (unbroadcast) shape."""
    yaw = boxes[..., 2]
    return boxes[..., 0], boxes[..., 1], np.cos(yaw), np.sin(yaw), 0.5 * boxes[..., 3], 0.5 * boxes[..., 4]


def _sat_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis test on broadcastable boxes (..., 5); True where they overlap."""
    ax, ay, ca, sa, la, wa = _trig(a)
    bx, by, cb, sb, lb, wb = _trig(b)
    dx, dy = bx - ax, by - ay
    # |cos Δ|, |sin Δ| with Δ = yaw_b − yaw_a.
    cd = np.abs(ca * cb + sa * sb)
    sd = np.abs(ca * sb - sa * cb)
    # Offset projected on a's axes (ua, va) and b's axes (ub, vb) vs the half-projections.
    # Written as "no axis separates" with <=, so a NaN box never overlaps anything.
    hit = np.abs(dx * ca + dy * sa) <= la + lb * cd + wb * sd
    hit &= np.abs(dy * ca - dx * sa) <= wa + lb * sd + wb * cd
    hit &= np.abs(dx * cb + dy * sb) <= lb + la * cd + wa * sd
    hit &= np.abs(dy * cb - dx * sb) <= wb + la * sd + wa * cd
    return hit


_PREFILTER_MIN = 4096
"""Pair count above which boxes_overlap filters before the exact test."""


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether oriented boxes a (..., 5) and b (..., 5) overlap, element-wise with broadcasting.

    Separating axis theorem for two rectangles: they are disjoint iff the centre offset
    projected on one of the four edge normals (two per box) exceeds the sum of the two
    boxes' half-projections on it. Large inputs go through a cascade that keeps the
    exact answer: pairs farther apart in x than the largest possible sum of
    circumscribed radii are dropped with one subtraction, then pairs whose own
    circumscribed circles are apart, and only the survivors get the trigonometric test.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    if int(np.prod(shape)) < _PREFILTER_MIN:
        return np.broadcast_to(_sat_overlap(a, b), shape).copy()
    if a.size == 0 or b.size == 0:
        return np.zeros(shape, dtype=bool)
    # Bound on any pair's sum of circumscribed radii, from the largest dimensions only.
    big = lambda v: np.fmax.reduce(v, axis=None)  # noqa: E731  (max ignoring NaN padding)
    reach = 0.5 * (np.hypot(big(a[..., 3]), big(a[..., 4])) + np.hypot(big(b[..., 3]), big(b[..., 4])))
    out = np.zeros(shape, dtype=bool)
    dx = b[..., 0] - a[..., 0]
    idx = np.nonzero(np.abs(dx) <= reach)
    if not len(idx[0]):
        return out
    aa = np.broadcast_to(a, shape + (5,))[idx]
    bb = np.broadcast_to(b, shape + (5,))[idx]
    ddx, ddy = bb[:, 0] - aa[:, 0], bb[:, 1] - aa[:, 1]
    rs = 0.5 * (np.sqrt(aa[:, 3] ** 2 + aa[:, 4] ** 2) + np.sqrt(bb[:, 3] ** 2 + bb[:, 4] ** 2))
    near = np.flatnonzero(ddx * ddx + ddy * ddy <= rs * rs)
    hit = _sat_overlap(aa[near], bb[near])
    out[tuple(i[near] for i in idx)] = hit
    return out


def ego_collisions(ego_box: np.ndarray, agent_boxes: np.ndarray, agent_valid: np.ndarray) -> np.ndarray:
    """Ego box (B, 5) against agent boxes (B, N, 5), valid (B, N) -> (B, N) bool overlap."""
    return boxes_overlap(ego_box[:, None, :], agent_boxes) & agent_valid


def ahead_of_rear_axle(ego_state: np.ndarray, agent_xy: np.ndarray, rear_axle_offset_m: float = 1.4) -> np.ndarray:
    """(B, N) bool: agent centres (B, N, 2) not behind the ego's rear axle line (ego state
    (B, ≥3) x, y, yaw): the agents a collision with would be the ego's fault by
    :func:`at_fault`'s geometry (one coming from behind is not)."""
    c, s = np.cos(ego_state[:, 2]), np.sin(ego_state[:, 2])
    dx = agent_xy[..., 0] - ego_state[:, None, 0]
    dy = agent_xy[..., 1] - ego_state[:, None, 1]
    return c[:, None] * dx + s[:, None] * dy >= -rear_axle_offset_m


def at_fault(
    ego_state: np.ndarray,
    agent_boxes: np.ndarray,
    agent_vel: np.ndarray,
    collided: np.ndarray,
    rear_axle_offset_m: float = 1.4,
    stopped_speed_mps: float = 0.5,
) -> np.ndarray:
    """Which collisions the ego is to blame for: (B, N) bool, False where no collision.

    ego_state:   (B, 4) x, y, yaw, v of the ego box centre.
    agent_boxes: (B, N, 5) agent boxes at the collision step.
    agent_vel:   (B, N, 2) world-frame agent velocity (m/s).
    collided:    (B, N) bool, the collisions to attribute.

    Rule: a collision is NOT at fault when
    - the ego is stopped: speed < ``stopped_speed_mps``; or
    - the ego is hit from behind: the agent's centre, in the ego frame, lies behind the
      ego's rear axle line (x < −``rear_axle_offset_m``, the axle's distance behind the
      box centre; default half the 2.8 m wheelbase) and the agent approaches the ego,
      i.e. the relative velocity (v_agent − v_ego) points from the agent towards the
      ego: (v_agent − v_ego) · (p_ego − p_agent) > 0.
    Every other collision is at fault (the ego moved into the agent).
    """
    ego_state = np.asarray(ego_state, dtype=np.float64)
    c, s = np.cos(ego_state[:, 2]), np.sin(ego_state[:, 2])
    dx = agent_boxes[..., 0] - ego_state[:, None, 0]
    dy = agent_boxes[..., 1] - ego_state[:, None, 1]
    ego_vel = ego_state[:, 3:4] * np.stack([c, s], -1)  # (B, 2)
    rel = agent_vel - ego_vel[:, None, :]
    approaching = -(rel[..., 0] * dx + rel[..., 1] * dy) > 0.0
    rear_hit = ~ahead_of_rear_axle(ego_state, agent_boxes[..., :2], rear_axle_offset_m) & approaching
    stopped = ego_state[:, 3] < stopped_speed_mps
    return collided & ~rear_hit & ~stopped[:, None]


def project_ego_boxes(
    ego_state: np.ndarray, ego_yaw_rate: np.ndarray, ego_size: np.ndarray, num_steps: int, dt_s: float = 0.1
) -> np.ndarray:
    """Ego boxes (B, L, 5) at k·dt, k = 0..L−1 (L = ``num_steps``), moving at constant speed and yaw rate.

    The exact constant-turn-rate path: yaw_k = yaw + ω t, and
    x_k = x + v/ω (sin yaw_k − sin yaw), y_k = y − v/ω (cos yaw_k − cos yaw), the straight
    line v t when |ω| is ~0 (the series form of the same expression, no branch jump).
    """
    ego_state = np.asarray(ego_state, dtype=np.float64)
    t = dt_s * np.arange(num_steps)[None]  # (1, L)
    x, y, yaw, v = (ego_state[:, i : i + 1] for i in range(4))
    w = np.asarray(ego_yaw_rate, dtype=np.float64)[:, None]
    dth = w * t
    # Chord of the arc: length v t · sinc(dth/2), direction yaw + dth/2.
    h = 0.5 * dth
    small = np.abs(h) < 1e-6
    f = np.where(small, 1.0 - h * h / 6.0, np.sin(h) / np.where(small, 1.0, h))
    chord = v * t * f
    mid = yaw + h
    L = num_steps
    size = np.asarray(ego_size, dtype=np.float64)
    return np.stack(
        [x + chord * np.cos(mid), y + chord * np.sin(mid), yaw + dth,
         np.broadcast_to(size[:, :1], (len(size), L)), np.broadcast_to(size[:, 1:2], (len(size), L))],
        -1,
    )


def time_to_collision(
    ego_state: np.ndarray,
    ego_yaw_rate: np.ndarray,
    ego_size: np.ndarray,
    agent_future: np.ndarray,
    agent_future_valid: np.ndarray,
    dt_s: float = 0.1,
    t_max_s: float = 3.0,
    subset: np.ndarray | None = None,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Time-to-collision T_t (B,) in seconds, the paper's definition (Sec. 3.3.2).

    ego_state:          (B, 4) x, y, yaw, v now.
    ego_yaw_rate:       (B,) rad/s, held constant over the look-ahead.
    ego_size:           (B, 2) length, width (m).
    agent_future:       (B, N, L', 5) logged agent boxes at t + k·dt, k = 0..L'−1.
    agent_future_valid: (B, N, L') bool (False past the log's end or for padding).

    The ego box is projected at k·dt for k = 0..L−1, the L = round(t_max/dt) + 1
    look-ahead steps (only the first min(L, L') steps are compared), and T_t = the first
    k·dt at which it overlaps any valid logged agent box at the same time; ``t_max_s``
    when there is none (so an overlap only at t_max also reads t_max). A current overlap
    gives 0.

    subset (B, N) bool: also return the TTC against only those agents, from the same
    overlap tests: ``(ttc, ttc_subset)``.
    """
    L = min(int(round(t_max_s / dt_s)) + 1, agent_future.shape[2])
    ego = project_ego_boxes(ego_state, ego_yaw_rate, ego_size, L, dt_s)  # (B, L, 5)
    full = np.ascontiguousarray(agent_future, dtype=np.float64)  # the kernel reads steps < L only: no copy
    fut = full[:, :, :L]
    B = len(ego)
    if fut.size:
        big = lambda v: np.fmax.reduce(v, axis=None)  # noqa: E731  (max ignoring NaN padding)
        reach = 0.5 * (np.hypot(big(ego[..., 3]), big(ego[..., 4])) + np.hypot(big(fut[..., 3]), big(fut[..., 4])))
        sub = np.zeros((B, fut.shape[1]), bool) if subset is None else np.ascontiguousarray(subset, bool)
        first, first_sub = first_overlaps(np.ascontiguousarray(ego), full,
                                          np.ascontiguousarray(agent_future_valid, dtype=bool), float(reach), sub,
                                          subset is not None)
    else:
        first = first_sub = np.full(B, L, np.int64)

    def first_s(first):
        return np.minimum(np.round(first * dt_s, 9), t_max_s)

    return first_s(first) if subset is None else (first_s(first), first_s(first_sub))
