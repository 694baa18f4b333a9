"""Turn a scene into a logged :class:`Clip`: simulate, map Frenet paths to the world,
log only what a sensor near the ego would see, and guarantee that nothing ever touches
the ego (re-simulating with a more cautious expert, or without the offending agent).
"""

from __future__ import annotations

import numpy as np

from rad2cli.data.clip import Clip, MapElement

from .boxes import ego_overlaps, pair_overlaps
from .roads import DS_M
from .scene import Scene
from .traffic import KIND_CYCLIST, KIND_PEDESTRIAN, KIND_PHANTOM, KIND_STATIC, SimResult, simulate

_KIND_NAME = {KIND_CYCLIST: "cyclist", KIND_PEDESTRIAN: "pedestrian", KIND_STATIC: "static"}
_PREFIX = {"vehicle": "veh", "cyclist": "cyc", "pedestrian": "ped", "static": "static"}


def _yaw_from_motion(vx: np.ndarray, vy: np.ndarray, default: np.ndarray) -> np.ndarray:
    """Heading (N, T) along the velocity where moving; held from the last (or, before any
    motion, the next) moving step when standing; ``default`` (N,) (T,) if never moving."""
    n, t = vx.shape
    moving = vx * vx + vy * vy > 0.3**2
    raw = np.arctan2(vy, vx)
    steps = np.broadcast_to(np.arange(t), (n, t))
    last = np.maximum.accumulate(np.where(moving, steps, -1), axis=1)
    first = np.argmax(moving, axis=1)
    use = np.where(last >= 0, last, first[:, None])
    yaw = np.take_along_axis(raw, use, axis=1)
    return np.where(moving.any(axis=1)[:, None], yaw, default)


class _Tracks:
    """World-frame arrays (N, T) of one simulation, ego first, plus who each row is."""

    def __init__(self, scene: Scene, veh, vkeep: np.ndarray, scr, skeep: np.ndarray, sim: SimResult):
        roads = scene.layout.roads
        T, dt = scene.num_steps, scene.dt_s
        out = [k != KIND_PHANTOM for k in scr.kind]
        sidx = np.flatnonzero(out)
        n_v = vkeep.size
        s = np.concatenate([sim.s, scr.s[:, sidx]], axis=1).T
        d = np.concatenate([sim.d, scr.d[:, sidx]], axis=1).T
        road = np.concatenate([veh.road, scr.road[sidx]]).astype(np.int64)
        x = np.empty_like(s)
        y = np.empty_like(s)
        head = np.empty_like(s)
        for r, rd in enumerate(roads):
            m = road == r
            if m.any():
                x[m], y[m] = rd.to_world(s[m], d[m])
                head[m] = rd.heading_at(s[m])
        vx = np.gradient(x, dt, axis=1)
        vy = np.gradient(y, dt, axis=1)
        # Standing vehicles face along their lane; oncoming ones the other way.
        lane_dir = np.array([roads[int(veh.road[i])].lane_dir[int(sim.lane[0, i])] for i in range(n_v)])
        default = head[:, 0].copy()
        default[:n_v] += np.where(lane_dir < 0, np.pi, 0.0)
        yaw = _yaw_from_motion(vx, vy, default[:, None])
        yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
        length = np.concatenate([veh.length, scr.length[sidx]])
        width = np.concatenate([veh.width, scr.width[sidx]])
        on_road = np.ones_like(s, dtype=bool)
        on_road[:n_v] = (s[:n_v] >= 0.0) & (s[:n_v] <= np.array([roads[int(r)].length_m for r in veh.road])[:, None])
        active = np.ones_like(s, dtype=bool)
        active[n_v:] = scr.active[:, sidx].T
        dist2 = (x - x[0]) ** 2 + (y - y[0]) ** 2
        self.valid = on_road & active & (dist2 <= scene.config.sensor_range_m**2)
        self.valid[0] = True
        self.x, self.y, self.yaw, self.vx, self.vy = x, y, yaw, vx, vy
        self.length = np.repeat(length[:, None], T, axis=1)
        self.width = np.repeat(width[:, None], T, axis=1)
        kinds = [_KIND_NAME.get(int(k), "vehicle") for k in veh.kind] + [_KIND_NAME[int(k)] for k in scr.kind[sidx]]
        self.kinds = np.array(kinds)
        # owner: ("v", original vehicle index) or ("s", original scripted index)
        self.owner = [("v", int(i)) for i in vkeep] + [("s", int(skeep[j])) for j in sidx]
        self.ego_s, self.ego_d, self.ego_lane = sim.s[:, 0], sim.d[:, 0], sim.lane[:, 0]

    def hits(self, margin_m: float) -> np.ndarray:
        return ego_overlaps(self.x, self.y, self.yaw, self.length, self.width, self.valid, 0, margin_m)

    def agent_clashes(self) -> list[tuple[int, int]]:
        """Overlapping pairs of non-ego agents, pedestrian pairs excepted (people pass close)."""
        rows = np.arange(1, self.x.shape[0])
        pairs = pair_overlaps(self.x, self.y, self.yaw, self.length, self.width, self.valid, rows)
        return [(i, j) for i, j in pairs if not (self.kinds[i] == "pedestrian" and self.kinds[j] == "pedestrian")]


def _route(scene: Scene, tr: _Tracks, spacing_m: float) -> MapElement:
    """The ego's intended centreline path: where it drove (lane centres, with its lane
    changes), from 20 m behind its start to 60 m beyond where it ends."""
    road = scene.layout.roads[0]
    s_e = np.maximum.accumulate(tr.ego_s)
    s_e = s_e + 1e-6 * np.arange(s_e.size)  # strictly increasing for interpolation
    lane_end = int(tr.ego_lane[-1])
    s0 = max(0.0, s_e[0] - 20.0)
    s1 = min(road.length_m - DS_M, s_e[-1] + 60.0)
    s = np.arange(s0, s1 - 0.3 * spacing_m, spacing_m)
    s = np.append(s, s1)
    d = np.interp(s, s_e, tr.ego_d)
    after = s > s_e[-1]
    if after.any():
        d_goal = np.interp(s[after], road.s, road.lane_d[lane_end])
        blend = np.clip((s[after] - s_e[-1]) / 20.0, 0.0, 1.0)
        d[after] = tr.ego_d[-1] + (d_goal - tr.ego_d[-1]) * blend
    x, y = road.to_world(s, d)
    return MapElement("route", "route", x, y)


def _is_key(scene: Scene, owner: tuple[str, int]) -> bool:
    kind, orig = owner
    return orig in (scene.key_vehicles if kind == "v" else scene.key_scripted) or (kind == "v" and orig == 0)


def realise(scene: Scene, clip_id: str) -> Clip:
    cfg = scene.config
    roads = scene.layout.roads
    drop_v: set[int] = set()
    drop_s: set[int] = set()
    cautious = 0
    for attempt in range(cfg.max_attempts + 1):
        veh, vkeep = scene.vehicle_arrays(drop_v, cautious)
        scr, skeep = scene.scripted_arrays(drop_s)
        sim = simulate(roads, veh, scr, scene.num_steps, scene.dt_s, scene.speed_script(vkeep),
                       scene.cut_in_list(vkeep, cautious))
        tr = _Tracks(scene, veh, vkeep, scr, skeep, sim)
        hits = tr.hits(cfg.collision_margin_m)
        clashes = tr.agent_clashes()
        scene.attempts = attempt + 1
        if not hits.any() and not clashes:
            break
        rows = np.flatnonzero(hits)
        # Between two agents, remove a background one: the vehicle if a pedestrian or a
        # parked car is involved, else the later-placed (further down the priority list).
        blame = []
        for i, j in clashes:
            cand = [k for k in (j, i) if not _is_key(scene, tr.owner[k])]
            movers = [k for k in cand if tr.kinds[k] in ("vehicle", "cyclist")]
            if movers or cand:
                blame.append((movers or cand)[0])
        if attempt == cfg.max_attempts:
            # Last resort: the offending agents are not logged at all.
            gone = np.unique(np.concatenate([rows, np.asarray(blame, dtype=np.int64)]))
            tr.valid[gone] = False
            scene.dropped += gone.size
            break
        key_hit = False
        for row in list(rows) + blame:
            kind, orig = tr.owner[row]
            if row in rows and _is_key(scene, tr.owner[row]):
                key_hit = True
            elif kind == "v" and orig not in drop_v:
                drop_v.add(orig)
                scene.dropped += 1
            elif kind == "s" and orig not in drop_s:
                drop_s.add(orig)
                scene.dropped += 1
        cautious += int(key_hit)

    keep = np.flatnonzero(tr.valid.any(axis=1))
    keep = keep[: cfg.max_tracks]
    valid = tr.valid[keep]
    arrays = {}
    for name in ("x", "y", "yaw", "vx", "vy", "length", "width"):
        arrays[name] = np.where(valid, getattr(tr, name)[keep], 0.0)
    counters: dict[str, int] = {}
    ids = []
    for row in keep:
        if row == 0:
            ids.append("ego")
            continue
        p = _PREFIX[str(tr.kinds[row])]
        counters[p] = counters.get(p, 0) + 1
        ids.append(f"{p}-{counters[p]:03d}")
    route = _route(scene, tr, cfg.map_spacing_m)
    return Clip(clip_id=clip_id, source="synthetic", scenario=scene.scenario, dt=scene.dt_s, ego_track_id="ego",
                track_ids=np.array(ids), kinds=tr.kinds[keep].copy(), valid=valid,
                map=scene.layout.map + (route,), **arrays)
