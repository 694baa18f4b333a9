"""Road geometry in Frenet form: a reference curve sampled every ``DS_M`` metres, with
lanes given as lateral offsets from it. Traffic is simulated in (s, d) and mapped to the
world frame at the end, so straight roads, curves and ramps share one code path.

Conventions: ``s`` is arc length along the reference (m), ``d`` the lateral offset
(m, left positive). Lanes are ordered right to left; lanes with ``lane_dir == +1`` run
along increasing ``s``, ``-1`` against it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DS_M = 0.5
"""Grid step of the road arrays along s (m)."""


@dataclass(frozen=True)
class Road:
    """One road: a reference curve and its lanes, sampled on a K-point s grid.

    ``lane_d`` is (L, K): lane-centre offsets (m), NaN where the lane does not exist.
    ``left_ok`` / ``right_ok`` are (L, K) bool: a vehicle in lane l may change to l+1 / l-1
    at that s.
    """

    s: np.ndarray  # (K,) m, 0, DS_M, 2 DS_M, ...
    x: np.ndarray  # (K,) m
    y: np.ndarray  # (K,) m
    heading: np.ndarray  # (K,) rad, unwrapped
    curvature: np.ndarray  # (K,) 1/m
    lane_d: np.ndarray  # (L, K) m
    lane_dir: np.ndarray  # (L,) +1 / -1
    left_ok: np.ndarray  # (L, K) bool
    right_ok: np.ndarray  # (L, K) bool
    lane_width_m: float
    speed_limit_mps: float

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    @property
    def num_lanes(self) -> int:
        return int(self.lane_d.shape[0])

    def to_world(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of Frenet points; ``s`` and ``d`` broadcast, any shape."""
        s = np.asarray(s, dtype=float)
        h = np.interp(s, self.s, self.heading)
        x = np.interp(s, self.s, self.x) - d * np.sin(h)
        y = np.interp(s, self.s, self.y) + d * np.cos(h)
        return x, y

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.s, self.heading)

    def index(self, s: np.ndarray) -> np.ndarray:
        """Nearest grid index of each s (clipped to the road)."""
        return np.clip(np.rint(np.asarray(s) / DS_M).astype(np.int64), 0, self.s.size - 1)


def curvature_profile(length_m: float, curves: list[tuple[float, float, float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Grid s (K,) and curvature (K,) of a road made of clothoid-ramped arcs.

    Each curve is (start_s_m, ramp_m, hold_m, curvature_1pm): curvature ramps linearly from
    0 over ``ramp_m``, holds over ``hold_m`` and ramps back, so heading stays smooth.
    """
    s = np.arange(0.0, length_m + DS_M / 2, DS_M)
    kappa = np.zeros_like(s)
    for s0, ramp, hold, k in curves:
        u = s - s0
        up = np.clip(u / ramp, 0.0, 1.0)
        down = np.clip((ramp + hold + ramp - u) / ramp, 0.0, 1.0)
        kappa += k * np.minimum(up, down) * (u > 0)
    return s, kappa


def integrate_curve(s: np.ndarray, kappa: np.ndarray, x0: float, y0: float, h0: float) -> tuple[np.ndarray, ...]:
    """Reference (x, y, heading), each (K,), of a curvature profile starting at a pose."""
    h = h0 + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(s))])
    hm = 0.5 * (h[1:] + h[:-1])  # midpoint rule keeps arcs round
    x = x0 + np.concatenate([[0.0], np.cumsum(np.cos(hm) * np.diff(s))])
    y = y0 + np.concatenate([[0.0], np.cumsum(np.sin(hm) * np.diff(s))])
    return x, y, h


def straight_lanes(num_points: int, n_fwd: int, n_onc: int, width_m: float) -> tuple[np.ndarray, ...]:
    """Constant lanes: ``n_fwd`` along s right of the reference, ``n_onc`` against s left of it.

    Returns lane_d (L, K), lane_dir (L,), left_ok (L, K), right_ok (L, K).
    """
    offs = [-(n_fwd - j - 0.5) * width_m for j in range(n_fwd)] + [(m + 0.5) * width_m for m in range(n_onc)]
    dirs = [1] * n_fwd + [-1] * n_onc
    lane_d = np.repeat(np.asarray(offs, dtype=float)[:, None], num_points, axis=1)
    lane_dir = np.asarray(dirs, dtype=np.int64)
    return (lane_d, lane_dir) + neighbour_masks(lane_d, lane_dir, width_m)


def neighbour_masks(lane_d: np.ndarray, lane_dir: np.ndarray, width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Where a lane change to the next lane left / right is allowed: the neighbour exists,
    runs the same way and lies one lane width away (so a separated ramp is not adjacent)."""
    L, K = lane_d.shape
    left = np.zeros((L, K), dtype=bool)
    right = np.zeros((L, K), dtype=bool)
    for l in range(L - 1):
        if lane_dir[l] != lane_dir[l + 1]:
            continue
        adj = np.abs(lane_d[l + 1] - lane_d[l] - width_m) < 0.2  # NaN compares False
        left[l] = adj
        right[l + 1] = adj
    return left, right


def make_road(s: np.ndarray, kappa: np.ndarray, pose: tuple[float, float, float], lane_d: np.ndarray,
              lane_dir: np.ndarray, left_ok: np.ndarray, right_ok: np.ndarray, width_m: float,
              speed_limit_mps: float) -> Road:
    x, y, h = integrate_curve(s, kappa, *pose)
    return Road(s=s, x=x, y=y, heading=h, curvature=kappa, lane_d=lane_d, lane_dir=lane_dir,
                left_ok=left_ok, right_ok=right_ok, lane_width_m=width_m, speed_limit_mps=speed_limit_mps)


def anticipated_speed(road: Road, direction: int, lat_accel_mps2: float, decel_mps2: float) -> np.ndarray:
    """Speed cap (K,) m/s a driver applies at each s: the curve speed sqrt(a_lat / |kappa|)
    ahead, reachable with comfortable braking. (The speed limit enters through each
    driver's desired speed instead, which humans spread around it.)

    v(s)^2 <= min over s' ahead of vlim(s')^2 + 2 b |s' - s|, as a cumulative minimum.
    """
    vlim = np.minimum(60.0, np.sqrt(lat_accel_mps2 / np.maximum(np.abs(road.curvature), 1e-9)))
    b2s = 2.0 * decel_mps2 * road.s
    if direction > 0:
        v2 = np.minimum.accumulate((vlim**2 + b2s)[::-1])[::-1] - b2s
    else:
        v2 = np.minimum.accumulate(vlim**2 - b2s) + b2s
    return np.sqrt(np.maximum(v2, 1.0))
