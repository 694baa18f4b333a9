"""Shared contracts of the simulator: configs and the batched observation.

Ego frame: origin at the ego's rear-axle-free centre, x forward, y left, metres.
Planned trajectories are ``(B, M, T_plan, 2)`` ego-frame (x, y) waypoints at
``PlanConfig.waypoint_dt_s`` after the current step (the current pose is not included).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

BEV_CHANNELS = (
    "drivable",
    "lane_center",
    "lane_boundary",
    "route",
    "vehicle",
    "pedestrian_cyclist",
    "agent_vx",
    "agent_vy",
)
"""Default raster channels. Occupancy channels are 0..1; velocity channels are ego-frame
m/s of the agent under the pixel (0 elsewhere)."""
OPTIONAL_BEV_CHANNELS = ("signal_stop",)
"""Channels a BEVConfig may add to the defaults (``channels = [..., "signal_stop"]``):
``signal_stop`` is occupancy of the stop lines of the signals that are red at the step (a
line across the controlled lane, ``RasterStyle.signal_half_width_m`` each side of the stop
point, ``line_width_px`` thick). Models trained on the defaults never see them."""
KNOWN_BEV_CHANNELS = BEV_CHANNELS + OPTIONAL_BEV_CHANNELS

AGENT_KINDS = ("vehicle", "pedestrian", "cyclist", "static")
MAP_TOKEN_KINDS = ("lane_center", "lane_boundary", "road_edge", "crosswalk")


@dataclass(frozen=True)
class PlanConfig:
    """Planning horizon shared by planners, the generator and the tracker."""

    horizon_s: float = 4.0
    """Planning horizon (s)."""
    waypoint_dt_s: float = 0.5
    """Time between planned waypoints (s)."""

    @property
    def num_waypoints(self) -> int:
        return int(round(self.horizon_s / self.waypoint_dt_s))


@dataclass(frozen=True)
class BEVConfig:
    """Raster geometry. Pixel (row r, col c) is at ego-frame
    x = (ego_row_px - r) * resolution_m, y = (ego_col_px - c) * resolution_m:
    up is forward, left is +y. Default: 48 m ahead, 16 m behind, 32 m each side."""

    resolution_m: float = 0.5
    """Metres per pixel."""
    height_px: int = 128
    width_px: int = 128
    ego_row_px: float = 96.0
    """Row of the ego centre (pixels from the top)."""
    ego_col_px: float = 64.0
    """Column of the ego centre."""
    channels: tuple[str, ...] = BEV_CHANNELS


@dataclass(frozen=True)
class ObsConfig:
    """Sizes of the padded vector observations."""

    num_map: int = 32
    """Nearest map elements kept (lane centres, boundaries, road edges, crosswalks)."""
    map_points: int = 10
    """Points per map element, resampled evenly along its visible part."""
    map_range_m: float = 50.0
    """Elements with no point within this distance are dropped."""
    num_agents: int = 16
    """Nearest agents kept."""
    history_steps: int = 11
    """Agent history length including the current step (1 s at 10 Hz)."""
    agent_range_m: float = 50.0
    route_points: int = 20
    """Route points ahead of the ego."""
    route_spacing_m: float = 2.5
    """Arc-length spacing of route points (m)."""


AGENT_FEATURES = ("x", "y", "cos_yaw", "sin_yaw", "vx", "vy", "length", "width")
MAP_FEATURES = ("x", "y")


@dataclass
class Observation:
    """What the planner sees for B environments, all in each ego's frame.

    bev:         (B, C, H, W) float32 raster or learned features
    map_pts:     (B, Nm, P, 2) float32 map polyline points
    map_kind:    (B, Nm) int64 index into MAP_TOKEN_KINDS
    map_mask:    (B, Nm) bool, True where an element is present
    agents:      (B, Na, Th, F) float32, F = AGENT_FEATURES, last history index = now
    agent_kind:  (B, Na) int64 index into AGENT_KINDS
    agent_mask:  (B, Na, Th) bool, True where the agent was observed at that step
    route:       (B, Pr, 2) float32 route points ahead
    route_mask:  (B, Pr) bool
    ego:         (B, 3) float32: speed (m/s), acceleration (m/s²), yaw rate (rad/s)
    """

    bev: torch.Tensor
    map_pts: torch.Tensor
    map_kind: torch.Tensor
    map_mask: torch.Tensor
    agents: torch.Tensor
    agent_kind: torch.Tensor
    agent_mask: torch.Tensor
    route: torch.Tensor
    route_mask: torch.Tensor
    ego: torch.Tensor

    @property
    def batch_size(self) -> int:
        return int(self.ego.shape[0])

    def index(self, idx) -> "Observation":
        """Select environments (a slice, index tensor or bool mask) from every field."""
        return Observation(**{k: getattr(self, k)[idx] for k in self.__dataclass_fields__})

    def to(self, device) -> "Observation":
        return Observation(**{k: getattr(self, k).to(device) for k in self.__dataclass_fields__})

    @staticmethod
    def cat(obs: list["Observation"]) -> "Observation":
        return Observation(
            **{k: torch.cat([o.__dict__[k] for o in obs], 0) for k in Observation.__dataclass_fields__}
        )
