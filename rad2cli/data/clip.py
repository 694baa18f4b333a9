"""One clip in memory: the ego, the other tracks and the map of a 10-20 s log segment.

Arrays are dense over tracks × steps so the simulator can batch them; steps where a
track was not observed have ``valid == False`` and zeros elsewhere. World frame:
metres, radians (yaw counter-clockwise from +x), m/s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TRACK_KINDS = ("vehicle", "pedestrian", "cyclist", "static")
MAP_KINDS = ("lane_center", "lane_boundary", "road_edge", "crosswalk", "route", "drivable_area")
"""Map element kinds. ``drivable_area`` is a closed polygon (first point not repeated);
the others are polylines. ``route`` is the ego's intended path (exactly one per clip)."""


@dataclass(frozen=True)
class MapElement:
    """A polyline or polygon of the clip's map, world frame (P points)."""

    element_id: str
    kind: str
    xs: np.ndarray  # (P,) m
    ys: np.ndarray  # (P,) m


@dataclass(frozen=True)
class Clip:
    """A log segment at a fixed rate. N tracks, T steps; the ego is one of the tracks.

    Per-track arrays have shape (N, T): x, y (m), yaw (rad), vx, vy (m/s, world frame),
    length, width (m), valid (bool). ``kinds`` is (N,) from :data:`TRACK_KINDS`.
    """

    clip_id: str
    source: str
    scenario: str
    dt: float  # s between steps
    ego_track_id: str
    track_ids: np.ndarray  # (N,) str
    kinds: np.ndarray  # (N,) str
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    length: np.ndarray
    width: np.ndarray
    valid: np.ndarray
    map: tuple[MapElement, ...] = field(default_factory=tuple)

    @property
    def num_steps(self) -> int:
        return int(self.x.shape[1])

    @property
    def num_tracks(self) -> int:
        return int(self.x.shape[0])

    @property
    def duration_s(self) -> float:
        return self.dt * (self.num_steps - 1)

    @property
    def ego_index(self) -> int:
        idx = np.flatnonzero(self.track_ids == self.ego_track_id)
        if idx.size != 1:
            raise ValueError(f"clip {self.clip_id}: ego track {self.ego_track_id!r} not found once")
        return int(idx[0])

    def map_of_kind(self, kind: str) -> list[MapElement]:
        return [m for m in self.map if m.kind == kind]

    @property
    def route(self) -> MapElement | None:
        routes = self.map_of_kind("route")
        return routes[0] if routes else None
