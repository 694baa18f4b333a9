"""Parameters of the synthetic log source and the scenario family names."""

from __future__ import annotations

from dataclasses import dataclass

from rad2cli.errors import Rad2InputError

SAFETY_SCENARIOS = ("lead_brake", "cut_in", "ped_crossing", "merge")
EFFICIENCY_SCENARIOS = ("slow_lead", "stop_and_go", "start_from_stop", "curve")
SCENARIOS: tuple[str, ...] = SAFETY_SCENARIOS + EFFICIENCY_SCENARIOS
"""Scenario family tags written to ``Clip.scenario``; the first four stress safety, the
last four efficiency (the paper's two reward terms)."""


@dataclass(frozen=True)
class SyntheticConfig:
    """How the procedural clips are drawn. Clip ``i`` gets family ``scenarios[i % len]``.

    Ranges are (low, high) and sampled uniformly per clip.
    """

    scenarios: tuple[str, ...] = SCENARIOS
    """Families to cycle through over clip indices (subset of :data:`SCENARIOS`)."""
    dt_s: float = 0.1
    """Seconds between logged steps (10 Hz)."""
    duration_range_s: tuple[float, float] = (10.0, 20.0)
    """Clip length in seconds; the step count is ``round(duration / dt) + 1``."""
    max_tracks: int = 40
    """Upper bound on tracks per clip, ego included; far background agents are dropped first."""
    sensor_range_m: float = 120.0
    """Agents farther than this from the ego (centre distance, m) are logged as invalid."""
    map_spacing_m: float = 1.5
    """Spacing of map polyline points along the road (m)."""
    traffic_density: float = 1.0
    """Multiplier (dimensionless) on the number of background vehicles per lane."""
    max_pedestrians: int = 6
    """Upper bound on pedestrians per clip (sidewalk walkers plus crossers)."""
    ego_reaction_delay_s: tuple[float, float] = (0.2, 0.5)
    """Expert driver reaction delay (s): its acceleration acts on what it saw this long ago."""
    ego_time_headway_s: tuple[float, float] = (1.3, 1.9)
    """Expert driver's IDM desired time headway (s)."""
    collision_margin_m: float = 0.3
    """Boxes are inflated by this (m) when checking that the expert never touches anyone."""
    max_attempts: int = 4
    """Re-simulations (with a more cautious expert, fewer background agents) before an
    offending agent is dropped outright."""

    def __post_init__(self) -> None:
        unknown = [s for s in self.scenarios if s not in SCENARIOS]
        if not self.scenarios or unknown:
            raise Rad2InputError(f"unknown scenario families {unknown}; choose from {list(SCENARIOS)}",
                                 field="scenarios")
        lo, hi = self.duration_range_s
        if not (1.0 <= lo <= hi <= 120.0):
            raise Rad2InputError(f"duration range {self.duration_range_s} s must satisfy 1 <= low <= high <= 120",
                                 field="duration_range_s")
        if not (0.01 <= self.dt_s <= 1.0):
            raise Rad2InputError(f"dt {self.dt_s} s outside [0.01, 1]", field="dt_s")
        if self.max_tracks < 2:
            raise Rad2InputError("max_tracks must be at least 2 (ego and one agent)", field="max_tracks")
        for name, low in (("traffic_density", 0), ("max_pedestrians", 0), ("max_attempts", 1)):
            if getattr(self, name) < low:
                raise Rad2InputError(f"{name} must be >= {low}", field=name)
