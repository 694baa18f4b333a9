"""A scene under construction: the layout plus the agents placed on it, their driver
parameters and scripts. Scenario builders fill it; :mod:`.realise` simulates it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import SyntheticConfig
from .layouts import Layout
from .traffic import (KIND_CYCLIST, KIND_PEDESTRIAN, KIND_PHANTOM, KIND_STATIC, KIND_VEHICLE, CutIn, Scripted,
                      SpeedScript, Vehicles)

VEHICLE_FIELDS = tuple(Vehicles.__dataclass_fields__)


@dataclass
class Scene:
    """Agents on a layout for ``num_steps`` steps of ``dt_s``. Vehicle 0 is the ego."""

    scenario: str
    layout: Layout
    num_steps: int
    dt_s: float
    rng: np.random.Generator
    config: SyntheticConfig
    vehicles: list[dict] = field(default_factory=list)
    scripted: list[dict] = field(default_factory=list)
    speed_rows: list[tuple[int, int, np.ndarray, float, float]] = field(default_factory=list)
    cut_ins: list[CutIn] = field(default_factory=list)
    key_vehicles: set[int] = field(default_factory=set)
    key_scripted: set[int] = field(default_factory=set)
    background: list[dict] = field(default_factory=list)  # candidates, admitted by budget
    attempts: int = 0  # simulations realise() needed (diagnostics)
    dropped: int = 0  # agents removed because they touched the ego (diagnostics)

    # --- drivers -----------------------------------------------------------------
    def driver(self, v_limit: float, kind: int = KIND_VEHICLE) -> dict:
        return driver_params(self.rng, v_limit, kind)

    def ego_driver(self, v_limit: float, lane_changes: bool) -> dict:
        return ego_params(self.rng, self.config, v_limit, lane_changes)

    # --- placing agents -------------------------------------------------------------
    def add_vehicle(self, params: dict, road: int, lane: int, s: float, v: float, key: bool = False) -> int:
        self.vehicles.append(dict(params, road=road, lane=lane, s=s, v=v))
        i = len(self.vehicles) - 1
        if key:
            self.key_vehicles.add(i)
        return i

    def lane_d(self, road: int, lane: int, s: float) -> float:
        rd = self.layout.roads[road]
        return float(rd.lane_d[lane, rd.index(s)])

    def fill_lane(self, road: int, lane: int, s_lo: float, s_hi: float, v_mean: float,
                  avoid: list[tuple[float, float]] = (), spacing_scale: float = 1.0) -> None:
        """Queue background candidates along a lane at headway-consistent spacings,
        keeping clear of ``avoid`` intervals of s (m)."""
        r = self.rng
        dens = max(self.config.traffic_density, 1e-3)
        rd = self.layout.roads[road]
        s = s_lo + r.uniform(0.0, 25.0)
        while s < s_hi:
            p = self.driver(rd.speed_limit_mps)
            v = min(p["v0"], v_mean) * r.uniform(0.9, 1.0)
            half = p["length"] / 2
            ok = not np.isnan(rd.lane_d[lane, rd.index(s)]) and 1.0 < s < rd.length_m - 1.0
            for a, b in avoid:
                ok &= (s + half + 3.0 < a) or (s - half - 3.0 > b)
            if ok:
                self.background.append(dict(p, road=road, lane=lane, s=s, v=v))
            gap = p["s0"] + v * p["headway"] * r.uniform(1.2, 4.0) * spacing_scale / dens + r.uniform(0, 15)
            s += p["length"] + gap

    # --- scripted entities -----------------------------------------------------------
    def add_scripted(self, road: int, s: np.ndarray, d: np.ndarray, kind: int, length: float, width: float,
                     tau: float, active: np.ndarray | None = None, key: bool = False) -> int:
        T = self.num_steps
        s = np.broadcast_to(np.asarray(s, float), (T,)).copy()
        d = np.broadcast_to(np.asarray(d, float), (T,)).copy()
        act = np.ones(T, bool) if active is None else np.asarray(active, bool)
        self.scripted.append(dict(road=road, s=s, d=d, kind=kind, length=length, width=width, tau=tau,
                                  active=act))
        i = len(self.scripted) - 1
        if key:
            self.key_scripted.add(i)
        return i

    def add_walker(self, road: int, s0: float, d: float, speed: float) -> int:
        """A pedestrian walking along a sidewalk at constant speed (m/s, signed along s)."""
        t = np.arange(self.num_steps) * self.dt_s
        return self.add_scripted(road, s0 + speed * t, d, KIND_PEDESTRIAN, 0.6, 0.6, tau=3.0)

    def add_crosser(self, road: int, s: float, d_start: float, d_end: float, speed: float, t_start_s: float,
                    key: bool = False) -> int:
        """A pedestrian waiting at the kerb, crossing from d_start to d_end at ``speed`` from
        ``t_start_s`` (may be negative: already on the road), then walking on along the sidewalk."""
        t = np.arange(self.num_steps) * self.dt_s
        span = abs(d_end - d_start)
        walked = np.clip((t - t_start_s) * speed, 0.0, None)
        d = d_start + np.sign(d_end - d_start) * np.minimum(walked, span)
        along = np.maximum(walked - span, 0.0) * (1 if self.rng.random() < 0.5 else -1)
        return self.add_scripted(road, s + along, d, KIND_PEDESTRIAN, 0.6, 0.6, tau=3.0, key=key)

    def add_static(self, road: int, s: float, d: float) -> int:
        r = self.rng
        return self.add_scripted(road, s, d, KIND_STATIC, r.uniform(4.2, 4.9), r.uniform(1.8, 1.95), tau=0.0)

    def add_stop_line(self, road: int, s: float, d_lo: float, d_hi: float, active: np.ndarray) -> int:
        """A signal's stop line as an invisible zero-length obstacle, present while red."""
        return self.add_scripted(road, s, 0.5 * (d_lo + d_hi), KIND_PHANTOM, 0.0, abs(d_hi - d_lo) - 0.4,
                                 tau=0.0, active=active)

    def add_parking(self, s_lo: float, s_hi: float, max_cars: int, avoid: list[tuple[float, float]] = ()) -> None:
        if self.layout.parking_d_m is None:
            return
        r = self.rng
        s = s_lo + r.uniform(0, 20)
        n = 0
        while s < s_hi and n < max_cars:
            if all((s + 5 < a) or (s - 5 > b) for a, b in avoid):
                self.add_static(0, s, self.layout.parking_d_m + r.uniform(-0.1, 0.1))
                n += 1
            s += r.uniform(6.0, 30.0)

    def add_sidewalk_walkers(self, count: int, s_lo: float, s_hi: float) -> None:
        r = self.rng
        for _ in range(count):
            side = self.layout.sidewalk_d_m[int(r.integers(0, 2))]
            direction = 1 if r.random() < 0.5 else -1
            # Keep to one side of the sidewalk by walking direction, so walkers pass, not collide.
            self.add_walker(0, r.uniform(s_lo, s_hi), side + 0.45 * direction + r.uniform(-0.1, 0.1),
                            r.uniform(1.0, 1.6) * direction)

    # --- scripts ---------------------------------------------------------------------
    def speed_profile(self, vehicle: int, t0: int, v_target: np.ndarray, decel: float, accel: float) -> None:
        """From step t0 on, pull the vehicle toward ``v_target`` (per step, NaN = free)."""
        self.speed_rows.append((vehicle, t0, np.asarray(v_target, float), decel, accel))

    # --- arrays for the simulator ---------------------------------------------------
    def admit_background(self, ego_s: float) -> None:
        """Keep the background candidates nearest the ego start within the track budget."""
        outputs = sum(1 for p in self.scripted if p["kind"] != KIND_PHANTOM)
        budget = max(0, self.config.max_tracks - len(self.vehicles) - outputs)
        order = sorted(self.background, key=lambda p: abs(p["s"] - ego_s) + (0 if p["road"] == 0 else 40.0))
        self.vehicles.extend(order[:budget])
        self.background = []

    def vehicle_arrays(self, drop: set[int], cautious: int) -> tuple[Vehicles, np.ndarray]:
        """Vehicles (minus ``drop``) as arrays, the expert made ``cautious`` levels more careful.
        Also returns the kept original indices."""
        keep = np.array([i for i in range(len(self.vehicles)) if i not in drop], dtype=np.int64)
        cols = {f: np.array([self.vehicles[i][f] for i in keep]) for f in VEHICLE_FIELDS}
        cols["delay_steps"] = cols["delay_steps"].astype(np.int64)
        cols["lc_enabled"] = cols["lc_enabled"].astype(bool)
        cols["hesitation"] = cols["hesitation"].astype(np.int64)
        if cautious:
            cols["delay_steps"][0] = max(0, int(cols["delay_steps"][0]) - 2 * cautious)
            cols["headway"][0] += 0.3 * cautious
            cols["tau_scale"][0] += 0.4 * cautious
            cols["lat_margin"][0] += 0.2 * cautious
            cols["b_comf"][0] += 0.5 * cautious
        return Vehicles(**cols), keep

    def scripted_arrays(self, drop: set[int]) -> tuple[Scripted, np.ndarray]:
        keep = np.array([i for i in range(len(self.scripted)) if i not in drop], dtype=np.int64)
        T = self.num_steps
        items = [self.scripted[i] for i in keep]
        if not items:
            z = np.zeros((T, 0))
            return Scripted(np.zeros(0, np.int64), z, z, z, z, np.zeros((T, 0), bool), np.zeros(0), np.zeros(0),
                            np.zeros(0), np.zeros(0, np.int64)), keep
        s = np.stack([p["s"] for p in items], axis=1)
        d = np.stack([p["d"] for p in items], axis=1)
        v_long = np.gradient(s, self.dt_s, axis=0)
        d_dot = np.gradient(d, self.dt_s, axis=0)
        return Scripted(road=np.array([p["road"] for p in items], np.int64), s=s, d=d, v_long=v_long, d_dot=d_dot,
                        active=np.stack([p["active"] for p in items], axis=1),
                        length=np.array([p["length"] for p in items], float),
                        width=np.array([p["width"] for p in items], float),
                        tau=np.array([p["tau"] for p in items], float),
                        kind=np.array([p["kind"] for p in items], np.int64)), keep

    def speed_script(self, keep: np.ndarray) -> SpeedScript:
        T, n = self.num_steps, keep.size
        col = {int(i): j for j, i in enumerate(keep)}
        vt = np.full((T, n), np.nan)
        dec = np.zeros((T, n))
        acc = np.zeros((T, n))
        for veh, t0, prof, de, ac in self.speed_rows:
            if veh not in col:
                continue
            seg = prof[: max(0, T - t0)]
            vt[t0:t0 + seg.size, col[veh]] = seg
            dec[t0:t0 + seg.size, col[veh]] = de
            acc[t0:t0 + seg.size, col[veh]] = ac
        return SpeedScript(vt, dec, acc)

    def cut_in_list(self, keep: np.ndarray, cautious: int) -> list[CutIn]:
        col = {int(i): j for j, i in enumerate(keep)}
        out = []
        for ci in self.cut_ins:
            if ci.vehicle in col:
                out.append(CutIn(**{**ci.__dict__, "vehicle": col[ci.vehicle],
                                    "min_gap_m": ci.min_gap_m + 3.0 * cautious}))
        return out


def driver_params(r: np.random.Generator, v_limit: float, kind: int = KIND_VEHICLE) -> dict:
    """Parameters of a background driver (human spread around the speed limit, m/s)."""
    p = dict(kind=kind, v0=v_limit * r.uniform(0.85, 1.15), headway=r.uniform(1.0, 1.8),
             a_max=r.uniform(1.0, 2.0), b_comf=r.uniform(1.5, 2.5), s0=r.uniform(1.5, 2.5), b_max=9.0,
             delay_steps=int(r.integers(0, 4)), politeness=r.uniform(0.1, 0.5),
             lc_threshold=r.uniform(0.1, 0.4), lc_enabled=bool(r.random() < 0.8),
             lc_duration_s=r.uniform(3.0, 5.0), hesitation=int(r.integers(0, 2)), lat_margin=0.2,
             tau_scale=1.0, d_offset=0.0, lat_accel=2.0)
    if kind == KIND_CYCLIST:
        p.update(length=1.8, width=0.7, v0=r.uniform(4.0, 7.0), a_max=1.0, lc_enabled=False)
    elif r.random() < 0.07:  # truck / bus
        p.update(length=r.uniform(8.0, 12.0), width=2.5, a_max=0.8, v0=min(p["v0"], 22.0))
    else:
        p.update(length=r.uniform(4.2, 5.0), width=r.uniform(1.75, 2.0))
    return p


def ego_params(r: np.random.Generator, c: SyntheticConfig, v_limit: float, lane_changes: bool) -> dict:
    """The expert: cautious IDM/MOBIL with a reaction delay and personal preferences."""
    return dict(kind=KIND_VEHICLE, length=r.uniform(4.6, 4.9), width=r.uniform(1.85, 1.95),
                v0=min(29.0, v_limit * r.uniform(0.95, 1.1)), headway=r.uniform(*c.ego_time_headway_s),
                a_max=r.uniform(1.2, 2.0), b_comf=r.uniform(2.0, 3.0), s0=r.uniform(2.0, 3.0), b_max=7.5,
                delay_steps=int(round(r.uniform(*c.ego_reaction_delay_s) / c.dt_s)),
                politeness=r.uniform(0.2, 0.5), lc_threshold=r.uniform(0.1, 0.3), lc_enabled=lane_changes,
                lc_duration_s=r.uniform(3.5, 5.5), hesitation=int(r.integers(0, 3)),
                lat_margin=r.uniform(0.3, 0.5), tau_scale=r.uniform(1.0, 1.3), d_offset=0.0,
                lat_accel=r.uniform(1.5, 2.5))
