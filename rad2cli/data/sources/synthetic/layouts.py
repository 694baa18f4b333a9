"""Procedural road layouts and their map elements: straight and curved multi-lane roads,
T and four-way junctions (main road plus a perpendicular cross road), and an on-ramp
with an acceleration lane. Each builder returns a :class:`Layout` whose ``map`` already
holds lane centres, lane boundaries, road edges, crosswalks and drivable-area polygons
(the ego's route is added after the ego has been simulated).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rad2cli.data.clip import MapElement

from .roads import DS_M, Road, curvature_profile, make_road, neighbour_masks, straight_lanes


@dataclass(frozen=True)
class Crosswalk:
    """A zebra across road ``road`` centred at ``s_m``, spanning d in [d_lo_m, d_hi_m]."""

    road: int
    s_m: float
    d_lo_m: float
    d_hi_m: float
    width_m: float = 3.0


@dataclass(frozen=True)
class StopLine:
    """Where a signal holds traffic of ``road`` moving in ``direction`` (+1 / -1).

    Vehicles stop before ``s_m``; the line blocks lateral span [d_lo_m, d_hi_m].
    """

    road: int
    direction: int
    s_m: float
    d_lo_m: float
    d_hi_m: float


@dataclass(frozen=True)
class Layout:
    """Roads (``roads[0]`` carries the ego) and the static map of one clip."""

    kind: str  # straight, curve, four_way, t_junction, merge
    roads: tuple[Road, ...]
    map: tuple[MapElement, ...]
    crosswalks: tuple[Crosswalk, ...] = ()
    stop_lines: tuple[StopLine, ...] = ()
    sidewalk_d_m: tuple[float, float] = (0.0, 0.0)  # road 0: right, left sidewalk centre offset
    parking_d_m: float | None = None  # road 0: lateral offset of parked-car centres
    junction_s_m: float | None = None  # road 0: s of the junction centre
    merge_lane: int | None = None  # road 0: index of the acceleration lane
    merge_join_s_m: float = 0.0  # where the ramp meets the main road
    merge_end_s_m: float = 0.0  # where the acceleration lane ends


class _MapWriter:
    """Collects map elements, sampling road offsets every ``spacing_m``."""

    def __init__(self, spacing_m: float):
        self.stride = max(1, int(round(spacing_m / DS_M)))
        self.elements: list[MapElement] = []

    def _indices(self, i0: int, i1: int) -> np.ndarray:
        idx = np.arange(i0, i1 + 1, self.stride)
        if idx[-1] != i1:
            idx = np.append(idx, i1)
        return idx

    def polyline(self, kind: str, eid: str, road: Road, d: np.ndarray, mask: np.ndarray) -> None:
        """One element per contiguous run of ``mask`` (K,) of the offset curve ``d`` (K,)."""
        for i0, i1 in _runs(mask):
            if i1 - i0 < 2:
                continue
            idx = self._indices(i0, i1)
            x, y = road.to_world(road.s[idx], d[idx])
            self.elements.append(MapElement(f"{eid}-{len(self.elements)}", kind, x, y))

    def strip_polygon(self, eid: str, road: Road, d_lo: np.ndarray, d_hi: np.ndarray, i0: int, i1: int) -> None:
        """Closed drivable polygon between two offset curves over grid indices [i0, i1]."""
        idx = self._indices(i0, i1)
        xr, yr = road.to_world(road.s[idx], d_lo[idx])
        xl, yl = road.to_world(road.s[idx], d_hi[idx])
        self.elements.append(MapElement(eid, "drivable_area", np.concatenate([xr, xl[::-1]]),
                                        np.concatenate([yr, yl[::-1]])))

    def crosswalk(self, eid: str, road: Road, cw: Crosswalk) -> None:
        s = np.array([cw.s_m - cw.width_m / 2, cw.s_m + cw.width_m / 2, cw.s_m + cw.width_m / 2,
                      cw.s_m - cw.width_m / 2, cw.s_m - cw.width_m / 2])
        d = np.array([cw.d_lo_m, cw.d_lo_m, cw.d_hi_m, cw.d_hi_m, cw.d_lo_m])
        x, y = road.to_world(s, d)
        self.elements.append(MapElement(eid, "crosswalk", x, y))  # closed outline


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive (start, end) index pairs of the True runs of a 1-D bool array."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def _outside(s: np.ndarray, intervals: list[tuple[float, float]]) -> np.ndarray:
    keep = np.ones(s.shape, dtype=bool)
    for a, b in intervals:
        keep &= (s < a) | (s > b)
    return keep


def _write_lanes(w: _MapWriter, r: int, road: Road, boundary_gaps: list[tuple[float, float]]) -> None:
    for l in range(road.num_lanes):
        w.polyline("lane_center", f"lane-{r}-{l}", road, road.lane_d[l], ~np.isnan(road.lane_d[l]))
    keep = _outside(road.s, boundary_gaps)
    for l in range(road.num_lanes - 1):
        adj = np.abs(road.lane_d[l + 1] - road.lane_d[l] - road.lane_width_m) < 0.2
        w.polyline("lane_boundary", f"bnd-{r}-{l}", road, 0.5 * (road.lane_d[l] + road.lane_d[l + 1]), adj & keep)


def _edges(road: Road, right_extra_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Right / left road-edge offsets (K,) from the outermost lanes (plus a right shoulder)."""
    half = road.lane_width_m / 2
    right = np.nanmin(road.lane_d, axis=0) - half - right_extra_m
    left = np.nanmax(road.lane_d, axis=0) + half
    return right, left


def _pose(rng: np.random.Generator) -> tuple[float, float, float]:
    """Random world placement so that planners cannot rely on absolute coordinates."""
    return float(rng.uniform(-500, 500)), float(rng.uniform(-500, 500)), float(rng.uniform(-np.pi, np.pi))


def open_road(rng: np.random.Generator, *, length_m: float, n_fwd: int, n_onc: int, lane_width_m: float,
              speed_limit_mps: float, curves: list[tuple[float, float, float, float]], parking: bool,
              crosswalk_s: list[float], spacing_m: float) -> Layout:
    """A road without junctions: straight or curved (``curves`` as in curvature_profile),
    optional right-side parking strip and mid-block crosswalks."""
    s, kappa = curvature_profile(length_m, curves)
    lane_d, lane_dir, left_ok, right_ok = straight_lanes(s.size, n_fwd, n_onc, lane_width_m)
    road = make_road(s, kappa, _pose(rng), lane_d, lane_dir, left_ok, right_ok, lane_width_m, speed_limit_mps)
    park_w = 2.5 if parking else 0.0
    right, left = _edges(road, park_w)
    w = _MapWriter(spacing_m)
    _write_lanes(w, 0, road, [])
    w.polyline("road_edge", "edge-0-r", road, right, np.ones(s.size, bool))
    w.polyline("road_edge", "edge-0-l", road, left, np.ones(s.size, bool))
    cws = tuple(Crosswalk(0, float(c), float(right[0]), float(left[0])) for c in crosswalk_s)
    for i, cw in enumerate(cws):
        w.crosswalk(f"cw-{i}", road, cw)
    w.strip_polygon("drv-0", road, right, left, 0, s.size - 1)
    kind = "curve" if curves and max(abs(c[3]) for c in curves) > 1 / 400 else "straight"
    return Layout(kind=kind, roads=(road,), map=tuple(w.elements), crosswalks=cws,
                  sidewalk_d_m=(float(right[0]) - 1.5, float(left[0]) + 1.5),
                  parking_d_m=(float(right[0]) + park_w / 2) if parking else None)


def junction(rng: np.random.Generator, *, length_m: float, junction_s_m: float, n_fwd: int, n_onc: int,
             lane_width_m: float, speed_limit_mps: float, cross_lanes_per_dir: int, tee_side: int,
             spacing_m: float) -> Layout:
    """A straight main road crossed by a perpendicular road at ``junction_s_m``.

    ``tee_side`` 0 makes a four-way junction; +1 / -1 a T with the cross road on the
    left / right only. Crosswalks sit on every leg, stop lines just before them.
    """
    s, kappa = curvature_profile(length_m, [])
    lane_d, lane_dir, left_ok, right_ok = straight_lanes(s.size, n_fwd, n_onc, lane_width_m)
    pose = _pose(rng)
    main = make_road(s, kappa, pose, lane_d, lane_dir, left_ok, right_ok, lane_width_m, speed_limit_mps)
    right, left = _edges(main)
    d_r, d_l = float(right[0]), float(left[0])

    # Cross road: its s axis runs along the main road's left normal, its centre at the junction.
    wc = lane_width_m
    half_c = cross_lanes_per_dir * wc
    leg = 70.0
    h_c = pose[2] + np.pi / 2
    jx, jy = main.to_world(np.array(junction_s_m), np.array(0.0))
    lo = 0.0 if tee_side > 0 else -leg + d_r
    hi = 0.0 if tee_side < 0 else leg + d_l
    c_len = hi - lo
    sc, kc = curvature_profile(c_len, [])
    start = (float(jx) + lo * np.cos(h_c), float(jy) + lo * np.sin(h_c), float(h_c))
    cl_d, cl_dir, cl_left, cl_right = straight_lanes(sc.size, cross_lanes_per_dir, cross_lanes_per_dir, wc)
    cross = make_road(sc, kc, start, cl_d, cl_dir, cl_left, cl_right, wc, min(speed_limit_mps, 13.0))
    sj = -lo  # junction centre in cross-road s

    w = _MapWriter(spacing_m)
    gap = (junction_s_m - half_c, junction_s_m + half_c)
    _write_lanes(w, 0, main, [gap])
    _write_lanes(w, 1, cross, [(sj + d_r, sj + d_l)])
    full = np.ones(s.size, bool)
    w.polyline("road_edge", "edge-0-r", main, right, full if tee_side > 0 else _outside(s, [gap]))
    w.polyline("road_edge", "edge-0-l", main, left, full if tee_side < 0 else _outside(s, [gap]))
    on_legs = _outside(sc, [(sj + d_r, sj + d_l)])
    cr, cl = np.full(sc.size, -half_c), np.full(sc.size, half_c)
    w.polyline("road_edge", "edge-1-r", cross, cr, on_legs)
    w.polyline("road_edge", "edge-1-l", cross, cl, on_legs)
    w.strip_polygon("drv-0", main, right, left, 0, s.size - 1)
    w.strip_polygon("drv-1", cross, cr, cl, 0, sc.size - 1)

    off = 2.5  # crosswalk centre beyond the junction box (m)
    cws = [Crosswalk(0, junction_s_m - half_c - off, d_r, d_l), Crosswalk(0, junction_s_m + half_c + off, d_r, d_l)]
    stops = [StopLine(0, 1, junction_s_m - half_c - off - 2.0, d_r, 0.0),
             StopLine(0, -1, junction_s_m + half_c + off + 2.0, 0.0, d_l)]
    if tee_side <= 0:  # right leg: cross traffic heading +s_c comes from there
        cws.append(Crosswalk(1, sj + d_r - off, -half_c, half_c))
        stops.append(StopLine(1, 1, sj + d_r - off - 2.0, -half_c, 0.0))
    if tee_side >= 0:
        cws.append(Crosswalk(1, sj + d_l + off, -half_c, half_c))
        stops.append(StopLine(1, -1, sj + d_l + off + 2.0, 0.0, half_c))
    for i, cw in enumerate(cws):
        w.crosswalk(f"cw-{i}", main if cw.road == 0 else cross, cw)
    return Layout(kind="four_way" if tee_side == 0 else "t_junction", roads=(main, cross), map=tuple(w.elements),
                  crosswalks=tuple(cws), stop_lines=tuple(stops), sidewalk_d_m=(d_r - 1.5, d_l + 1.5),
                  junction_s_m=junction_s_m)


def on_ramp(rng: np.random.Generator, *, length_m: float, n_fwd: int, lane_width_m: float, speed_limit_mps: float,
            ramp_start_s_m: float, join_s_m: float, end_s_m: float, spacing_m: float) -> Layout:
    """A one-way road whose rightmost lane (index 0) is an on-ramp: it approaches from the
    right, runs alongside as an acceleration lane from ``join_s_m`` and ends at ``end_s_m``."""
    s, kappa = curvature_profile(length_m, [])
    base_d, _, _, _ = straight_lanes(s.size, n_fwd + 1, 0, lane_width_m)
    lane_d = base_d.copy()
    d_m = lane_d[0, 0]
    sep = 14.0  # lateral offset of the ramp where it starts (m)
    u = np.clip((s - ramp_start_s_m) / (join_s_m - ramp_start_s_m), 0.0, 1.0)
    ramp = d_m - sep * 0.5 * (1 + np.cos(np.pi * u))
    lane_d[0] = np.where((s >= ramp_start_s_m) & (s <= end_s_m), ramp, np.nan)
    lane_dir = np.ones(n_fwd + 1, dtype=np.int64)
    left_ok, right_ok = neighbour_masks(lane_d, lane_dir, lane_width_m)
    left_ok[0] &= s >= join_s_m + 5.0
    right_ok[1] = False  # nobody moves onto the ramp
    road = make_road(s, kappa, _pose(rng), lane_d, lane_dir, left_ok, right_ok, lane_width_m, speed_limit_mps)

    half = lane_width_m / 2
    main_right = np.full(s.size, lane_d[1, 0] - half)
    taper = 40.0
    accel = np.interp(s, [join_s_m, end_s_m, end_s_m + taper], [d_m - half, d_m - half, lane_d[1, 0] - half],
                      left=main_right[0], right=main_right[0])
    outer_right = np.where(s >= join_s_m, np.minimum(main_right, accel), main_right)
    left = np.full(s.size, lane_d[-1, 0] + half)
    w = _MapWriter(spacing_m)
    _write_lanes(w, 0, road, [])
    i_j = int(road.index(join_s_m))
    i_r = int(road.index(ramp_start_s_m))
    before = np.arange(s.size) <= i_j
    ramp_part = (np.arange(s.size) >= i_r) & before
    w.polyline("road_edge", "edge-0-l", road, left, np.ones(s.size, bool))
    w.polyline("road_edge", "edge-0-r-main", road, main_right, before)  # up to the gore
    w.polyline("road_edge", "edge-0-r-gore", road, ramp + half, ramp_part)
    w.polyline("road_edge", "edge-0-r-ramp", road, ramp - half, ramp_part)
    w.polyline("road_edge", "edge-0-r", road, outer_right, s >= join_s_m)
    w.strip_polygon("drv-0", road, outer_right, left, 0, s.size - 1)
    w.strip_polygon("drv-1", road, ramp - half, ramp + half, i_r, min(i_j + 2, s.size - 1))
    return Layout(kind="merge", roads=(road,), map=tuple(w.elements), merge_lane=0,
                  merge_join_s_m=join_s_m, merge_end_s_m=end_s_m,
                  sidewalk_d_m=(float(main_right[0]) - 1.5, float(left[0]) + 1.5))
