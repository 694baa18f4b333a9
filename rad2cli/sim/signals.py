"""Traffic signals in the simulator: packed per clip, and the rules a rollout is held to.

A signal is a stop line: through its stop point p, across the direction d (heading
``heading``) of the lane it controls, as wide as ``2 · lateral_tol_m``. For an ego
position q the line coordinates are u = (q − p)·d (m beyond the line, negative before
it) and w = (q − p)·n (m to the left of the lane's centre, n = d turned left).

- **Red-light infraction** (:func:`signal_infractions`): the ego's centre crosses a stop
  line (u < 0 at step t − 1, u ≥ 0 at step t) with |w| ≤ ``lateral_tol_m``, heading within
  ``max_heading_rad`` of d, while the signal's class at step t is "stop". Where several
  lines are crossed at once (adjacent lanes), the laterally nearest one counts.
  The centre rather than the front bumper: stop points are annotated to about a metre,
  and a logged driver who stopped with the nose over the line has not run the light.
- **False stop**: the ego stands (speed < ``stopped_speed_mps``) for at least
  ``min_stop_s`` without a break, within ``stop_zone_m`` before a stop line (−zone ≤ u < 0,
  |w| ≤ tol, heading aligned) whose signal is "go" at every one of those steps, while the
  logged ego crossed that line during the clip (the log drove on).

Where a clip has no signals both are undefined: the per-rollout values are NaN (see
:func:`rad2cli.sim.results.rollout_table`), never 0, so a rate over clips counts only
clips with signals.

The direction d is the controlled lane's (the ``lane_center`` element named by
``lane_id``, at its point nearest the stop point); where the map lacks that lane, the
route's direction at the stop point's projection onto it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rad2cli.data.clip import Clip, SIGNAL_CLASSES
from rad2cli.data.signals import lane_heading
from rad2cli.geometry import project_to_polylines, wrap_angle

STOP, CAUTION, GO = (SIGNAL_CLASSES.index(c) for c in ("stop", "caution", "go"))


@dataclass(frozen=True)
class SignalRules:
    """Thresholds of the red-light and false-stop checks (module docstring)."""

    lateral_tol_m: float = 1.9
    """Half width of a stop line: a lane's half width (m), as ``SceneConfig.lane_half_width_m``."""
    max_heading_rad: float = np.pi / 3
    """The ego counts as driving along the signal's lane within this heading difference (rad)."""
    stop_zone_m: float = 8.0
    """A false stop lies this close before the line (m, ego centre): a 4.5 m car whose nose
    stopped 2 m before the line has its centre 4.25 m before it."""
    min_stop_s: float = 3.0
    """A false stop lasts at least this long (s)."""
    stopped_speed_mps: float = 0.5
    """Below this speed the ego stands (m/s), as ``EnvConfig.stopped_speed_mps``."""


@dataclass(frozen=True)
class SceneSignals:
    """The signals of S packed clips, K = the most any clip has (padded), T steps.

    xy (S, K, 2) stop points (m, world); heading (S, K) the direction d (rad); cls (S, K, T)
    int8 class per step (:data:`rad2cli.data.clip.SIGNAL_CLASSES`; padding and steps past
    a clip's end: unknown); mask (S, K) real signals; route_s, route_lat (S, K) the stop
    point's arc length and signed offset on the clip's route (m); along_route (S, K) the
    lane direction within ``max_heading_rad`` of the route's there (default rules)."""

    xy: np.ndarray
    heading: np.ndarray
    cls: np.ndarray
    mask: np.ndarray
    route_s: np.ndarray
    route_lat: np.ndarray
    along_route: np.ndarray

    @property
    def any(self) -> bool:
        return bool(self.mask.any())

    def has(self, scene_idx: np.ndarray) -> np.ndarray:
        """(B,) whether clips scene_idx (B,) carry any signal."""
        return self.mask[np.asarray(scene_idx, np.int64)].any(-1)


def pack_signals(clips: tuple[Clip, ...], route: np.ndarray, route_s: np.ndarray, num_steps: int,
                 rules: SignalRules = SignalRules()) -> SceneSignals:
    """Pack the clips' signals against their packed routes (S, R, 2) with arc lengths (S, R)."""
    S, T = len(clips), int(num_steps)
    K = max([len(c.signals) for c in clips] + [0])
    xy = np.zeros((S, K, 2))
    heading = np.zeros((S, K))
    cls = np.zeros((S, K, T), np.int8)
    mask = np.zeros((S, K), bool)
    lane_head = np.full((S, K), np.nan)
    for s, c in enumerate(clips):
        for k, sig in enumerate(c.signals):
            xy[s, k] = sig.stop_x, sig.stop_y
            cls[s, k, :c.num_steps] = sig.classes()
            mask[s, k] = True
            lane_head[s, k] = lane_heading(c, sig)
    rs = np.zeros((S, K))
    lat = np.zeros((S, K))
    along = np.zeros((S, K), bool)
    if K:
        rs, lat = project_to_polylines(xy, route, arc_length=route_s)
        # the route's direction at each projection (its segment's)
        j = np.clip(np.array([np.searchsorted(route_s[s], rs[s], side="right") - 1 for s in range(S)]), 0,
                    route.shape[1] - 2)
        b = np.arange(S)[:, None]
        d = route[b, j + 1] - route[b, j]
        route_head = np.arctan2(d[..., 1], d[..., 0])
        heading = np.where(np.isfinite(lane_head), lane_head, route_head)
        along = mask & (np.abs(wrap_angle(heading - route_head)) <= rules.max_heading_rad)
    return SceneSignals(xy, heading, cls, mask, rs, lat, along)


def line_coordinates(xy: np.ndarray, yaw: np.ndarray, stop_xy: np.ndarray, heading: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions xy (B, T, 2) and yaws (B, T) against the stop lines (B, K, 2), (B, K):
    u, w (B, K, T) m (module docstring) and the heading difference (B, K, T) rad."""
    d = np.stack([np.cos(heading), np.sin(heading)], -1)[:, :, None]  # (B, K, 1, 2)
    rel = xy[:, None] - stop_xy[:, :, None]  # (B, K, T, 2)
    u = (rel * d).sum(-1)
    w = rel[..., 1] * d[..., 0] - rel[..., 0] * d[..., 1]
    return u, w, wrap_angle(yaw[:, None] - heading[:, :, None])


def _crossings(u: np.ndarray, w: np.ndarray, dyaw: np.ndarray, ok: np.ndarray, rules: SignalRules) -> np.ndarray:
    """(B, T) index of the stop line crossed between steps t − 1 and t (the laterally nearest
    of those crossed), −1 where none. u, w, dyaw (B, K, T); ok (B, K, T) usable samples."""
    B, K, T = u.shape
    out = np.full((B, T), -1, np.int64)
    if K == 0 or T < 2:
        return out
    cross = (ok[..., 1:] & ok[..., :-1] & (u[..., :-1] < 0) & (u[..., 1:] >= 0)
             & (np.abs(w[..., 1:]) <= rules.lateral_tol_m) & (np.abs(dyaw[..., 1:]) <= rules.max_heading_rad))
    dist = np.where(cross, np.abs(w[..., 1:]), np.inf)
    k = np.argmin(dist, 1)  # (B, T-1)
    out[:, 1:] = np.where(cross.any(1), k, -1)
    return out


def _longest_run(flags: np.ndarray) -> np.ndarray:
    """(B,) the longest run of consecutive True along the last axis of (B, T)."""
    f = np.asarray(flags, bool)
    idx = np.arange(f.shape[-1])
    last_false = np.maximum.accumulate(np.where(~f, idx, -1), axis=-1)
    return np.where(f, idx - last_false, 0).max(-1, initial=0)


def signal_infractions(state: np.ndarray, steps: np.ndarray, log_pose: np.ndarray, log_valid: np.ndarray,
                       sig: SceneSignals, scene_idx: np.ndarray, dt: float,
                       rules: SignalRules = SignalRules()) -> tuple[np.ndarray, np.ndarray]:
    """Red lights run and false stops of B rollouts (module docstring).

    state (B, T, 4): simulated ego x, y, yaw, v per clip step; steps (B, T) bool: the
    steps the rollout covers (its start and the steps it drove); log_pose (B, T, 3) and
    log_valid (B, T): the logged ego of each rollout's clip; scene_idx (B,) into ``sig``.
    Returns (ran_red (B,) bool, false_stop (B,) bool); both False for clips without signals
    (the caller marks those NaN)."""
    s = np.asarray(scene_idx, np.int64)
    B, T = steps.shape
    if sig.mask.shape[1] == 0:
        return np.zeros(B, bool), np.zeros(B, bool)
    xy, head, cls, mask = sig.xy[s], sig.heading[s], sig.cls[s][..., :T], sig.mask[s]
    u, w, dyaw = line_coordinates(state[..., :2], state[..., 2], xy, head)
    ok = steps[:, None] & mask[..., None]
    crossed = _crossings(u, w, dyaw, ok, rules)  # (B, T)
    c = np.take_along_axis(cls, np.maximum(crossed, 0)[:, None], 1)[:, 0]  # class of the crossed signal at t
    ran_red = ((crossed >= 0) & (c == STOP)).any(1)
    # lines the logged ego crossed during the clip
    lu, lw, ldyaw = line_coordinates(log_pose[..., :2], log_pose[..., 2], xy, head)
    lcross = _crossings(lu, lw, ldyaw, log_valid[:, None] & mask[..., None], rules)
    log_drove = (lcross[:, None, :] == np.arange(mask.shape[1])[None, :, None]).any(2)  # (B, K)
    zone = (ok & (u < 0) & (u >= -rules.stop_zone_m) & (np.abs(w) <= rules.lateral_tol_m)
            & (np.abs(dyaw) <= rules.max_heading_rad) & log_drove[..., None] & (cls == GO))
    standing = steps & (state[..., 3] < rules.stopped_speed_mps)
    held = zone & standing[:, None]
    need = int(np.ceil(rules.min_stop_s / dt - 1e-9))
    false_stop = (_longest_run(held.reshape(-1, T)).reshape(B, -1) >= need).any(1)
    return ran_red, false_stop
