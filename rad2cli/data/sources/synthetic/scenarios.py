"""Scenario families: each builder draws a layout, places the ego and a *key* agent that
creates the family's defining event, and adds background traffic, pedestrians and parked
cars. Timings are chosen so that an ego holding its initial speed would collide in the
safety families (the expert avoids it by reacting).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import SyntheticConfig
from .layouts import Layout, junction, on_ramp, open_road
from .scene import Scene, driver_params, ego_params
from .traffic import KIND_CYCLIST, CutIn


def _duration_steps(rng: np.random.Generator, config: SyntheticConfig, min_s: float = 0.0) -> int:
    lo, hi = config.duration_range_s
    lo = max(lo, min(hi, min_s))
    return int(round(rng.uniform(lo, hi) / config.dt_s)) + 1


def _lanes(rng: np.random.Generator, fwd: tuple[int, ...], onc: tuple[int, ...]) -> tuple[int, int]:
    """(n_fwd, n_onc) with 2-4 lanes in total."""
    combos = [(f, o) for f in fwd for o in onc if 2 <= f + o <= 4]
    return combos[int(rng.integers(len(combos)))]


def _gentle_curves(rng: np.random.Generator, length_m: float) -> list[tuple[float, float, float, float]]:
    if rng.random() < 0.6:
        return []
    r = rng.uniform(250.0, 900.0) * (1 if rng.random() < 0.5 else -1)
    return [(rng.uniform(0.0, max(1.0, length_m - 300.0)), 30.0, rng.uniform(50.0, 200.0), 1.0 / r)]


def _road_length(ego_s: float, v0: float, steps: int, dt: float) -> float:
    return ego_s + 1.05 * v0 * steps * dt + 140.0


def _background(sc: Scene, ego_lane: int, ego_s: float, *, skip_lanes: tuple[int, ...] = (),
                ego_lane_ahead_from: float | None = None, v_mean: float | None = None,
                spacing_scale: float = 1.0, followers: bool = True) -> None:
    """Traffic on road 0: every lane except ``skip_lanes``; in the ego lane, followers
    behind and (optionally) vehicles beyond ``ego_lane_ahead_from``."""
    rd = sc.layout.roads[0]
    ego = sc.vehicles[0]
    v_mean = rd.speed_limit_mps if v_mean is None else v_mean
    horizon = ego_s + v_mean * sc.num_steps * sc.dt_s + 80.0
    for lane in range(rd.num_lanes):
        if lane in skip_lanes:
            continue
        if rd.lane_dir[lane] < 0:
            sc.fill_lane(0, lane, ego_s - 40.0, min(rd.length_m, ego_s + 2 * v_mean * sc.num_steps * sc.dt_s),
                         v_mean, spacing_scale=spacing_scale)
        elif lane == ego_lane:
            clear = ego["length"] + ego["v"] * 1.4 + 8.0
            if followers:
                sc.fill_lane(0, lane, ego_s - 90.0, ego_s - clear, v_mean, spacing_scale=spacing_scale)
            if ego_lane_ahead_from is not None:
                sc.fill_lane(0, lane, ego_lane_ahead_from, horizon, v_mean, spacing_scale=spacing_scale)
        else:
            sc.fill_lane(0, lane, ego_s - 80.0, horizon, v_mean, avoid=[(ego_s - 8.0, ego_s + 8.0)],
                         spacing_scale=spacing_scale)


def _urban_extras(sc: Scene, ego_s: float, avoid: list[tuple[float, float]]) -> None:
    r = sc.rng
    sc.add_parking(ego_s - 40.0, ego_s + 250.0, int(r.integers(0, 6)), avoid)
    sc.add_sidewalk_walkers(int(r.integers(0, min(3, sc.config.max_pedestrians) + 1)), ego_s - 30.0, ego_s + 150.0)


def _crosswalk_avoid(sc: Scene) -> list[tuple[float, float]]:
    out = [(cw.s_m - 6.0, cw.s_m + 6.0) for cw in sc.layout.crosswalks if cw.road == 0]
    if sc.layout.junction_s_m is not None:
        out.append((sc.layout.junction_s_m - 25.0, sc.layout.junction_s_m + 25.0))
    return out


@dataclass(frozen=True)
class RoadDraw:
    """The random road every builder starts from (drawn in this order from the rng)."""

    steps: int  # clip length in steps (num_steps, both ends included)
    n_fwd: int  # lanes in the ego's direction
    n_onc: int  # oncoming lanes
    v_lim: float  # m/s, speed limit
    lane_width: float  # m
    ego_s: float  # m, ego start along road 0
    length: float  # m, road length: the ego's start plus 1.05 × plan speed × duration plus 140 m
    dt_s: float  # s, step

    @property
    def duration_s(self) -> float:
        return (self.steps - 1) * self.dt_s


def _draw_road(rng: np.random.Generator, config: SyntheticConfig, *, fwd: tuple[int, ...],
               onc: tuple[int, ...] | None, v_lim_mps: tuple[float, float], min_s: float = 0.0,
               ego_s_m: tuple[float, float] = (100.0, 140.0), plan_speed_mps: float | None = None) -> RoadDraw:
    """Duration (at least ``min_s`` s), lane counts, speed limit, lane width and ego start.

    ``onc=None``: a one-way road with ``fwd[0]..fwd[-1]`` lanes drawn uniformly; otherwise
    see :func:`_lanes`. The road is long enough for an ego at ``plan_speed_mps``
    (default 1.12 × the speed limit) to stay on it.
    """
    steps = _duration_steps(rng, config, min_s)
    if onc is None:
        n_fwd, n_onc = int(rng.integers(fwd[0], fwd[-1] + 1)), 0
    else:
        n_fwd, n_onc = _lanes(rng, fwd, onc)
    v_lim = float(rng.uniform(*v_lim_mps))
    w = _lane_width(rng)
    ego_s = float(rng.uniform(*ego_s_m))
    v_plan = 1.12 * v_lim if plan_speed_mps is None else plan_speed_mps
    return RoadDraw(steps=steps, n_fwd=n_fwd, n_onc=n_onc, v_lim=v_lim, lane_width=w, ego_s=ego_s,
                    length=_road_length(ego_s, v_plan, steps, config.dt_s), dt_s=config.dt_s)


def _open_road(rng: np.random.Generator, config: SyntheticConfig, rd: RoadDraw, *,
               curves: list[tuple[float, float, float, float]], parking: bool, crosswalk_s: list[float]) -> Layout:
    return open_road(rng, length_m=rd.length, n_fwd=rd.n_fwd, n_onc=rd.n_onc, lane_width_m=rd.lane_width,
                     speed_limit_mps=rd.v_lim, curves=curves, parking=parking, crosswalk_s=crosswalk_s,
                     spacing_m=config.map_spacing_m)


def _junction(rng: np.random.Generator, config: SyntheticConfig, rd: RoadDraw, *, junction_s_m: float,
              cross_lanes_per_dir: int, tee_side: int) -> Layout:
    return junction(rng, length_m=rd.length, junction_s_m=junction_s_m, n_fwd=rd.n_fwd, n_onc=rd.n_onc,
                    lane_width_m=rd.lane_width, speed_limit_mps=rd.v_lim, cross_lanes_per_dir=cross_lanes_per_dir,
                    tee_side=tee_side, spacing_m=config.map_spacing_m)


def _new(scenario: str, rng: np.random.Generator, config: SyntheticConfig, steps: int, layout) -> Scene:
    return Scene(scenario=scenario, layout=layout, num_steps=steps, dt_s=config.dt_s, rng=rng, config=config)


def _lane_width(rng: np.random.Generator) -> float:
    return float(rng.uniform(3.2, 3.7))


def _cross_traffic(sc: Scene, red_from_step: int) -> None:
    """Vehicles on the cross road; their signal is red from ``red_from_step`` on."""
    if len(sc.layout.roads) < 2:
        return
    cross = sc.layout.roads[1]
    active = np.arange(sc.num_steps) >= red_from_step
    for st in sc.layout.stop_lines:
        if st.road == 1:
            sc.add_stop_line(1, st.s_m, st.d_lo_m, st.d_hi_m, active)
    # Nobody starts inside the junction: approach queues before the stop line, and
    # vehicles that already crossed beyond the far crosswalk.
    box: list[tuple[float, float]] = []
    for st in sc.layout.stop_lines:
        if st.road == 1:
            box.append((st.s_m - 2.0, st.s_m + 2.0))
    lo = min(a for a, _ in box) if box else 0.0
    hi = max(b for _, b in box) if box else cross.length_m
    if len(box) == 1:  # T junction: the box reaches to the cross road's end at the main road
        lo, hi = (lo, cross.length_m) if cross.lane_dir[0] > 0 and box[0][0] > cross.length_m / 2 else (0.0, hi)
    for lane in range(cross.num_lanes):
        sc.fill_lane(1, lane, 2.0, cross.length_m - 2.0, cross.speed_limit_mps * 0.8, avoid=[(lo, hi)],
                     spacing_scale=1.5)


def _main_signal(sc: Scene, red_until_step: int) -> None:
    """Stop lines of the main road, red for steps before ``red_until_step``."""
    active = np.arange(sc.num_steps) < red_until_step
    if not active.any():
        return
    for st in sc.layout.stop_lines:
        if st.road == 0:
            sc.add_stop_line(0, st.s_m, st.d_lo_m, st.d_hi_m, active)


# --- safety families ------------------------------------------------------------------

def lead_brake(rng: np.random.Generator, config: SyntheticConfig) -> Scene:
    rd = _draw_road(rng, config, fwd=(1, 2, 3), onc=(0, 1, 2), v_lim_mps=(10.0, 22.0))
    n_fwd, v_lim, ego_s, dur = rd.n_fwd, rd.v_lim, rd.ego_s, rd.duration_s
    if rng.random() < 0.35 and v_lim < 17:
        layout = _junction(rng, config, rd, junction_s_m=ego_s + rng.uniform(40.0, 120.0),
                           cross_lanes_per_dir=int(rng.integers(1, 3)), tee_side=int(rng.integers(-1, 2)))
    else:
        layout = _open_road(rng, config, rd, curves=_gentle_curves(rng, rd.length),
                            parking=v_lim < 16 and rng.random() < 0.6, crosswalk_s=[])
    sc = _new("lead_brake", rng, config, rd.steps, layout)
    e_lane = int(rng.integers(n_fwd))
    ego = sc.ego_driver(v_lim, lane_changes=False)
    v_e = ego["v0"] * rng.uniform(0.85, 1.0)
    sc.add_vehicle(ego, 0, e_lane, ego_s, v_e)
    lead = sc.driver(v_lim)
    lead.update(v0=v_e * rng.uniform(1.0, 1.05), lc_enabled=False, length=rng.uniform(4.2, 5.0), width=1.9)
    gap = ego["s0"] + v_e * ego["headway"] * rng.uniform(0.9, 1.3)
    lead_s = ego_s + 0.5 * (ego["length"] + lead["length"]) + gap
    k = sc.add_vehicle(lead, 0, e_lane, lead_s, v_e, key=True)
    t_b = rng.uniform(2.5, max(2.6, min(8.0, dur - 7.0)))
    v_f = 0.0 if rng.random() < 0.6 else v_e * rng.uniform(0.2, 0.5)
    hold = int(rng.uniform(2.0, 5.0) / config.dt_s) + int(v_e / 5.0 / config.dt_s)
    sc.speed_profile(k, int(t_b / config.dt_s), np.full(hold, v_f), float(rng.uniform(5.0, 8.0)), 0.0)
    if len(layout.roads) > 1:
        _main_signal(sc, 0)
        _cross_traffic(sc, 0)
    _background(sc, e_lane, ego_s, ego_lane_ahead_from=lead_s + 40.0 + lead["length"])
    if v_lim < 15:
        _urban_extras(sc, ego_s, _crosswalk_avoid(sc))
    sc.admit_background(ego_s)
    return sc


def cut_in(rng: np.random.Generator, config: SyntheticConfig) -> Scene:
    rd = _draw_road(rng, config, fwd=(2, 3), onc=(0, 1), v_lim_mps=(12.0, 25.0))
    n_fwd, v_lim, ego_s, dur, steps = rd.n_fwd, rd.v_lim, rd.ego_s, rd.duration_s, rd.steps
    layout = _open_road(rng, config, rd, curves=_gentle_curves(rng, rd.length), parking=False, crosswalk_s=[])
    sc = _new("cut_in", rng, config, steps, layout)
    e_lane = int(rng.integers(n_fwd))
    c_lane = e_lane + 1 if e_lane == 0 or (e_lane < n_fwd - 1 and rng.random() < 0.5) else e_lane - 1
    ego = sc.ego_driver(v_lim, lane_changes=False)
    v_e = ego["v0"] * rng.uniform(0.95, 1.0)
    sc.add_vehicle(ego, 0, e_lane, ego_s, v_e)
    cutter = sc.driver(v_lim)
    dv = rng.uniform(2.0, 5.0)
    cutter.update(v0=v_e + dv, lc_enabled=False, length=rng.uniform(4.2, 5.0), width=rng.uniform(1.8, 1.95),
                  delay_steps=0)
    t_trig = rng.uniform(2.0, max(2.1, min(6.0, dur - 7.0)))
    g = rng.uniform(4.0, 10.0)
    c_s = ego_s + 0.5 * (ego["length"] + cutter["length"]) + g - dv * t_trig
    k = sc.add_vehicle(cutter, 0, c_lane, c_s, v_e + dv, key=True)
    lc_dur = rng.uniform(2.0, 3.5)
    sc.cut_ins.append(CutIn(vehicle=k, target_lane=e_lane, min_gap_m=g, min_s_m=-np.inf,
                            earliest_step=int(1.0 / config.dt_s), latest_step=int((t_trig + 3.0) / config.dt_s),
                            duration_s=lc_dur, post_speed_mps=max(1.0, v_e - rng.uniform(3.0, 6.0)),
                            post_decel_mps2=rng.uniform(2.5, 4.0), post_delay_steps=int(0.4 * lc_dur / config.dt_s),
                            post_steps=steps))
    if rng.random() < 0.5:
        sc.add_vehicle(dict(sc.driver(v_lim), v0=v_e, lc_enabled=False), 0, e_lane, ego_s + 90 + rng.uniform(0, 40),
                       v_e)
    _background(sc, e_lane, ego_s, skip_lanes=(c_lane,), ego_lane_ahead_from=ego_s + 150.0)
    sc.fill_lane(0, c_lane, ego_s - 90.0, c_s - 35.0, v_lim)  # the cutter's lane: only behind it
    sc.admit_background(ego_s)
    return sc


def ped_crossing(rng: np.random.Generator, config: SyntheticConfig) -> Scene:
    rd = _draw_road(rng, config, fwd=(1, 2), onc=(1,), v_lim_mps=(9.0, 14.0))
    n_fwd, n_onc, v_lim, w, ego_s, dur = rd.n_fwd, rd.n_onc, rd.v_lim, rd.lane_width, rd.ego_s, rd.duration_s
    r = rng
    e_lane = int(r.integers(n_fwd))
    # Pedestrian and crossing point first: the ego (at constant speed) would meet the
    # pedestrian at the ego lane centre at t_arr.
    v_p = r.uniform(2.2, 3.0) if r.random() < 0.1 else r.uniform(1.1, 1.7)
    from_right = r.random() < 0.6
    use_junction = r.random() < 0.4
    parking = not use_junction and r.random() < 0.5  # parked cars hide the pedestrian
    # Offsets of the sidewalks are known from the lane counts (reference at the divider).
    d_r, d_l = -n_fwd * w - (2.5 if parking else 0.0) - 1.5, n_onc * w + 1.5
    d_start, d_end = (d_r, d_l) if from_right else (d_l, d_r)
    d_lane = -(n_fwd - e_lane - 0.5) * w
    t_walk = abs(d_lane - d_start) / v_p
    t_arr = max(r.uniform(4.0, min(8.0, dur - 3.0)), t_walk + 0.5)
    ego = ego_params(rng, config, v_lim, lane_changes=False)
    v_e = ego["v0"] * r.uniform(0.9, 1.0)
    s_cw = ego_s + ego["length"] / 2 + v_e * t_arr
    if use_junction:
        half_c = int(r.integers(1, 3)) * w
        layout = _junction(rng, config, rd, junction_s_m=s_cw + half_c + 2.5,
                           cross_lanes_per_dir=int(round(half_c / w)), tee_side=int(r.integers(-1, 2)))
    else:
        layout = _open_road(rng, config, rd, curves=[], parking=parking, crosswalk_s=[s_cw])
    sc = _new("ped_crossing", rng, config, rd.steps, layout)
    sc.add_vehicle(ego, 0, e_lane, ego_s, v_e)
    sc.add_crosser(0, s_cw + r.uniform(-0.8, 0.8), d_start, d_end, v_p, t_arr - t_walk, key=True)
    if len(layout.roads) > 1:
        _main_signal(sc, 0)
        _cross_traffic(sc, 0)
    _background(sc, e_lane, ego_s, ego_lane_ahead_from=s_cw + 60.0)
    sc.add_parking(ego_s - 40.0, ego_s + 200.0, int(r.integers(2, 7)), [(s_cw - 4.0, s_cw + 4.0)])
    sc.add_sidewalk_walkers(int(r.integers(0, min(3, config.max_pedestrians - 1) + 1)), ego_s - 30, ego_s + 150)
    sc.admit_background(ego_s)
    return sc


def merge(rng: np.random.Generator, config: SyntheticConfig) -> Scene:
    rd = _draw_road(rng, config, fwd=(1, 2, 3), onc=None, v_lim_mps=(18.0, 27.0), ego_s_m=(180.0, 220.0))
    n_fwd, v_lim, ego_s, dur, steps = rd.n_fwd, rd.v_lim, rd.ego_s, rd.duration_s, rd.steps
    r = rng
    ego = ego_params(rng, config, v_lim, lane_changes=False)
    v_e = ego["v0"] * r.uniform(0.9, 1.0)
    merger = driver_params(rng, v_lim)
    dv = r.uniform(1.0, 4.0)
    merger.update(v0=v_e + dv, lc_enabled=False, length=r.uniform(4.2, 5.0), width=r.uniform(1.8, 1.95),
                  delay_steps=0)
    t_trig = r.uniform(3.0, max(3.1, min(7.0, dur - 6.0)))
    g = r.uniform(4.0, 10.0)
    s_trig = ego_s + 0.5 * (ego["length"] + merger["length"]) + g + v_e * t_trig
    s_m0 = s_trig - (v_e + dv) * t_trig
    join = s_trig - r.uniform(10.0, 30.0)
    ramp_start = max(5.0, min(join - 90.0, s_m0 - 20.0))
    end = s_trig + r.uniform(60.0, 120.0)
    layout = on_ramp(rng, length_m=rd.length, n_fwd=n_fwd, lane_width_m=rd.lane_width, speed_limit_mps=v_lim,
                     ramp_start_s_m=ramp_start, join_s_m=join, end_s_m=end, spacing_m=config.map_spacing_m)
    sc = _new("merge", rng, config, steps, layout)
    sc.add_vehicle(ego, 0, 1, ego_s, v_e)
    k = sc.add_vehicle(merger, 0, 0, s_m0, v_e + dv, key=True)
    lc_dur = r.uniform(2.5, 4.0)
    sc.cut_ins.append(CutIn(vehicle=k, target_lane=1, min_gap_m=g, min_s_m=join + 5.0, earliest_step=0,
                            latest_step=int((end - 40.0 - s_m0) / (v_e + dv) / config.dt_s),
                            duration_s=lc_dur, post_speed_mps=max(2.0, v_e - r.uniform(2.0, 5.0)),
                            post_decel_mps2=r.uniform(1.5, 3.0), post_delay_steps=int(0.4 * lc_dur / config.dt_s),
                            post_steps=steps))
    _background(sc, 1, ego_s, skip_lanes=(0,), ego_lane_ahead_from=s_trig + 90.0)
    sc.admit_background(ego_s)
    return sc


# --- efficiency families ----------------------------------------------------------------

def slow_lead(rng: np.random.Generator, config: SyntheticConfig) -> Scene:
    rd = _draw_road(rng, config, fwd=(2, 3), onc=(0, 1, 2), v_lim_mps=(13.0, 25.0))
    n_fwd, v_lim, ego_s = rd.n_fwd, rd.v_lim, rd.ego_s
    layout = _open_road(rng, config, rd, curves=_gentle_curves(rng, rd.length), parking=False, crosswalk_s=[])
    sc = _new("slow_lead", rng, config, rd.steps, layout)
    e_lane = int(rng.integers(n_fwd))
    free_lane = e_lane + 1 if e_lane + 1 < n_fwd else e_lane - 1
    ego = sc.ego_driver(v_lim, lane_changes=True)
    v_e = ego["v0"] * rng.uniform(0.85, 1.0)
    sc.add_vehicle(ego, 0, e_lane, ego_s, v_e)
    lead = sc.driver(v_lim)
    v_l = ego["v0"] * rng.uniform(0.4, 0.65)
    lead.update(v0=v_l, lc_enabled=False)
    lead_s = ego_s + 0.5 * (ego["length"] + lead["length"]) + rng.uniform(15.0, 45.0)
    sc.add_vehicle(lead, 0, e_lane, lead_s, v_l, key=True)
    _background(sc, e_lane, ego_s, skip_lanes=(free_lane,), ego_lane_ahead_from=lead_s + 40.0, v_mean=v_l * 1.1)
    sc.fill_lane(0, free_lane, ego_s - 150.0, ego_s - 90.0, v_lim)  # far behind only
    sc.admit_background(ego_s)
    return sc


def stop_and_go(rng: np.random.Generator, config: SyntheticConfig) -> Scene:
    rd = _draw_road(rng, config, fwd=(1, 2, 3), onc=(0, 1, 2), v_lim_mps=(10.0, 16.0), min_s=14.0,
                    plan_speed_mps=20.0)
    n_fwd, v_lim, ego_s, steps, dt = rd.n_fwd, rd.v_lim, rd.ego_s, rd.steps, rd.dt_s
    layout = _open_road(rng, config, rd, curves=_gentle_curves(rng, rd.length),
                        parking=v_lim < 15 and rng.random() < 0.5, crosswalk_s=[])
    sc = _new("stop_and_go", rng, config, steps, layout)
    r = rng
    e_lane = int(r.integers(n_fwd))
    ego = sc.ego_driver(v_lim, lane_changes=False)
    v1 = r.uniform(5.0, 8.0)
    sc.add_vehicle(ego, 0, e_lane, ego_s, v1)
    # Wave of the lead: cruise, brake to a stop, wait, pull away, repeat.
    prof = []
    v = v1
    prof += [v] * int(r.uniform(0.5, 1.5) / dt)
    while len(prof) < steps:
        dec = r.uniform(2.5, 4.0)
        v_low = r.uniform(0.0, 0.3)
        prof += list(np.linspace(v, v_low, max(2, int((v - v_low) / dec / dt))))
        prof += [v_low] * int(r.uniform(2.5, 4.0) / dt)
        v = r.uniform(5.0, 8.0)
        acc = r.uniform(1.2, 2.0)
        prof += list(np.linspace(v_low, v, max(2, int((v - v_low) / acc / dt))))
        prof += [v] * int(r.uniform(1.0, 3.0) / dt)
    gap = ego["s0"] + v1 * ego["headway"] * r.uniform(1.0, 1.2)
    s_next = ego_s + ego["length"] / 2 + gap
    lead = dict(sc.driver(v_lim), lc_enabled=False, length=r.uniform(4.2, 5.0))
    k = sc.add_vehicle(lead, 0, e_lane, s_next + lead["length"] / 2, v1, key=True)
    sc.speed_profile(k, 0, np.asarray(prof[:steps]), 4.5, 3.0)
    _background(sc, e_lane, ego_s, v_mean=v1 + 1.0, spacing_scale=0.4)
    for p in sc.background:  # the other forward lanes crawl too
        if layout.roads[0].lane_dir[p["lane"]] > 0:
            p["v0"] = min(p["v0"], r.uniform(5.0, 9.0))
    if v_lim < 14:
        _urban_extras(sc, ego_s, [])
    sc.admit_background(ego_s)
    return sc


def start_from_stop(rng: np.random.Generator, config: SyntheticConfig) -> Scene:
    rd = _draw_road(rng, config, fwd=(1, 2), onc=(1, 2), v_lim_mps=(10.0, 15.0), min_s=12.0, plan_speed_mps=20.0)
    n_fwd, n_onc, v_lim, w, ego_s, steps, dt = rd.n_fwd, rd.n_onc, rd.v_lim, rd.lane_width, rd.ego_s, rd.steps, rd.dt_s
    r = rng
    ego = ego_params(rng, config, v_lim, lane_changes=False)
    e_lane = int(r.integers(n_fwd))
    n_queue = int(r.integers(0, 3))
    queue = [dict(driver_params(rng, v_lim), lc_enabled=False, delay_steps=int(r.integers(3, 9)),
                  length=r.uniform(4.2, 5.0)) for _ in range(n_queue)]
    # The queue, front to back, ends with the ego at rest exactly s0 behind its leader.
    ahead = sum(q["length"] + q["s0"] for q in queue) + ego["s0"] + ego["length"] / 2
    half_c = int(r.integers(1, 3)) * w
    stop_s = ego_s + ahead
    js = stop_s + 4.5 + half_c
    layout = _junction(rng, config, rd, junction_s_m=js, cross_lanes_per_dir=int(round(half_c / w)),
                       tee_side=int(r.integers(-1, 2)) if r.random() < 0.4 else 0)
    stop_s = next(st.s_m for st in layout.stop_lines if st.road == 0 and st.direction == 1)
    sc = _new("start_from_stop", rng, config, steps, layout)
    s = stop_s
    placed = []
    for q in queue:
        s -= q["s0"] + q["length"] / 2
        placed.append((q, s))
        s -= q["length"] / 2
    ego_pos = s - ego["s0"] - ego["length"] / 2
    sc.add_vehicle(ego, 0, e_lane, ego_pos, 0.0)
    for q, qs in placed:
        sc.add_vehicle(q, 0, e_lane, qs, 0.0, key=True)
    t_green = r.uniform(0.5, 3.0)
    green_step = int(t_green / dt)
    _main_signal(sc, green_step)
    _cross_traffic(sc, max(0, int((t_green - r.uniform(3.0, 4.0)) / dt)))
    if r.random() < 0.5:  # someone still on the crosswalk in front when the light turns
        cw = min((c for c in layout.crosswalks if c.road == 0), key=lambda c: abs(c.s_m - stop_s))
        v_p = r.uniform(1.2, 1.6)
        fr = r.random() < 0.5
        a, b = (cw.d_lo_m - 1.5, cw.d_hi_m + 1.5) if fr else (cw.d_hi_m + 1.5, cw.d_lo_m - 1.5)
        t_done = t_green + r.uniform(-1.0, 1.5)  # leaves the road about when the light turns
        sc.add_crosser(0, cw.s_m + r.uniform(-0.7, 0.7), a, b, v_p, t_done - abs(b - a) / v_p)
    # Other forward lanes queue too; oncoming traffic waits at its own line.
    for lane in range(n_fwd):
        if lane != e_lane:
            s = stop_s
            for _ in range(int(r.integers(0, 4))):
                q = dict(sc.driver(v_lim), lc_enabled=False, delay_steps=int(r.integers(3, 9)))
                s -= q["s0"] + q["length"] / 2
                sc.add_vehicle(q, 0, lane, s, 0.0)
                s -= q["length"] / 2
    onc_stop = next(st.s_m for st in layout.stop_lines if st.road == 0 and st.direction == -1)
    for lane in range(n_fwd, n_fwd + n_onc):
        s = onc_stop
        for _ in range(int(r.integers(0, 3))):
            q = dict(sc.driver(v_lim), lc_enabled=False)
            s += q["s0"] + q["length"] / 2
            sc.add_vehicle(q, 0, lane, s, 0.0)
            s += q["length"] / 2
        sc.fill_lane(0, lane, s + 20.0, s + 200.0, v_lim)
    sc.fill_lane(0, e_lane, ego_pos - 80.0, ego_pos - 15.0, 5.0)
    sc.add_sidewalk_walkers(int(r.integers(0, min(3, config.max_pedestrians - 1) + 1)), ego_s - 30, ego_s + 120)
    sc.admit_background(ego_pos)
    return sc


def curve(rng: np.random.Generator, config: SyntheticConfig) -> Scene:
    rd = _draw_road(rng, config, fwd=(1, 2), onc=(0, 1, 2), v_lim_mps=(15.0, 25.0))
    n_fwd, v_lim, w, ego_s = rd.n_fwd, rd.v_lim, rd.lane_width, rd.ego_s
    ego = ego_params(rng, config, v_lim, lane_changes=True)
    v_e = ego["v0"] * rng.uniform(0.9, 1.0)
    v_c = v_e * rng.uniform(0.55, 0.8)
    radius = float(np.clip(v_c**2 / ego["lat_accel"], 30.0, 250.0))
    sign = 1 if rng.random() < 0.5 else -1
    ramp = rng.uniform(20.0, 40.0)
    angle = np.deg2rad(rng.uniform(40.0, 120.0))
    hold = max(10.0, angle * radius - ramp)
    c0 = ego_s + v_e * rng.uniform(2.0, 5.0)
    curves = [(c0, ramp, hold, sign / radius)]
    if rng.random() < 0.4:  # S-bend
        r2 = float(np.clip(radius * rng.uniform(0.8, 1.5), 30.0, 300.0))
        curves.append((c0 + 2 * ramp + hold + rng.uniform(20.0, 60.0), ramp, max(10.0, angle * r2 * 0.7 - ramp),
                       -sign / r2))
    layout = _open_road(rng, config, rd, curves=curves, parking=False, crosswalk_s=[])
    sc = _new("curve", rng, config, rd.steps, layout)
    e_lane = int(rng.integers(n_fwd))
    sc.add_vehicle(ego, 0, e_lane, ego_s, v_e)
    _background(sc, e_lane, ego_s, ego_lane_ahead_from=ego_s + 80.0 if rng.random() < 0.4 else None,
                spacing_scale=1.5)
    if rng.random() < 0.25 and n_fwd == 2:
        other = 1 - e_lane
        cyc = sc.driver(v_lim, KIND_CYCLIST)
        cyc["d_offset"] = -0.5 * w + 0.7 if other == 0 else 0.0
        sc.add_vehicle(cyc, 0, other, ego_s + rng.uniform(30.0, 80.0), cyc["v0"])
    sc.admit_background(ego_s)
    return sc


BUILDERS = {"lead_brake": lead_brake, "cut_in": cut_in, "ped_crossing": ped_crossing, "merge": merge,
            "slow_lead": slow_lead, "stop_and_go": stop_and_go, "start_from_stop": start_from_stop,
            "curve": curve}
