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
SIGNAL_STATES = ("unknown", "stop", "caution", "go", "arrow_stop", "arrow_caution", "arrow_go", "flashing_stop",
                 "flashing_caution")
"""Traffic-signal states, stored as their index (int8). The order is WOMD's
``TrafficSignalLaneState.State`` (LANE_STATE_UNKNOWN = 0 … LANE_STATE_FLASHING_CAUTION = 8)."""
SIGNAL_CLASSES = ("unknown", "stop", "caution", "go")
"""What a state means to a driver (:data:`SIGNAL_CLASS_OF_STATE`): red, yellow, green or no rule."""
SIGNAL_CLASS_OF_STATE = (0, 1, 2, 3, 1, 2, 3, 0, 2)
"""Class index of each state index. As MetaDrive's ``MetaDriveType.simplify_light_status``:
arrows count as their colour, a flashing red (a stop sign: stop, then go) as unknown,
a flashing yellow as caution."""


@dataclass(frozen=True)
class MapElement:
    """A polyline or polygon of the clip's map, world frame (P points)."""

    element_id: str
    kind: str
    xs: np.ndarray  # (P,) m
    ys: np.ndarray  # (P,) m


@dataclass(frozen=True)
class TrafficSignal:
    """A traffic signal controlling one lane of the clip (T steps), world frame.

    ``state`` (T,) int8 indexes :data:`SIGNAL_STATES` per step (0 "unknown" where the log
    did not observe it). ``lane_id`` is the ``element_id`` of the controlled lane's
    ``lane_center`` element ("" when the map does not hold it). The stop point is where a
    vehicle in that lane stops (m)."""

    signal_id: str
    lane_id: str
    stop_x: float  # m
    stop_y: float  # m
    state: np.ndarray  # (T,) int8 into SIGNAL_STATES

    def classes(self) -> np.ndarray:
        """(T,) int8 into :data:`SIGNAL_CLASSES`."""
        return np.asarray(SIGNAL_CLASS_OF_STATE, np.int8)[np.asarray(self.state, np.int64)]


@dataclass(frozen=True)
class Clip:
    """A log segment at a fixed rate. N tracks, T steps; the ego is one of the tracks.

    Per-track arrays have shape (N, T): x, y (m), yaw (rad), vx, vy (m/s, world frame),
    length, width (m), valid (bool). ``kinds`` is (N,) from :data:`TRACK_KINDS`.
    ``signals``: the traffic signals the log recorded (none for most sources).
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
    signals: tuple[TrafficSignal, ...] = field(default_factory=tuple)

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
