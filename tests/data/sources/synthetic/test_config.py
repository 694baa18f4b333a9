"""The synthetic source's parameters (``synthetic/config``): the documented defaults, the
family names split by objective, and the validation of every field."""

from __future__ import annotations

import dataclasses

import pytest

from rad2cli.data.sources.synthetic import generate_clip
from rad2cli.data.sources.synthetic.config import (
    EFFICIENCY_SCENARIOS,
    SAFETY_SCENARIOS,
    SCENARIOS,
    SyntheticConfig,
)
from rad2cli.errors import Rad2InputError


def test_config_is_validated():
    with pytest.raises(Rad2InputError, match="scenario"):
        SyntheticConfig(scenarios=("drifting",))
    with pytest.raises(Rad2InputError):
        SyntheticConfig(duration_range_s=(20.0, 10.0))
    only = SyntheticConfig(scenarios=("curve",))
    assert generate_clip(1, 0, only).scenario == "curve"


def test_defaults_are_the_documented_values_and_frozen():
    c = SyntheticConfig()
    assert (c.scenarios, c.dt_s, c.duration_range_s, c.max_tracks) == (SCENARIOS, 0.1, (10.0, 20.0), 40)
    assert (c.sensor_range_m, c.map_spacing_m, c.collision_margin_m, c.max_attempts) == (120.0, 1.5, 0.3, 4)
    assert SCENARIOS == SAFETY_SCENARIOS + EFFICIENCY_SCENARIOS and len(set(SCENARIOS)) == 8
    assert set(SAFETY_SCENARIOS) == {"lead_brake", "cut_in", "ped_crossing", "merge"}
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.dt_s = 0.2


@pytest.mark.parametrize("kw, field", [
    ({"scenarios": ()}, "scenarios"), ({"duration_range_s": (0.5, 10.0)}, "duration_range_s"),
    ({"duration_range_s": (10.0, 121.0)}, "duration_range_s"), ({"dt_s": 0.001}, "dt_s"), ({"dt_s": 2.0}, "dt_s"),
    ({"max_tracks": 1}, "max_tracks"), ({"traffic_density": -0.1}, "traffic_density"),
    ({"max_pedestrians": -1}, "max_pedestrians"), ({"max_attempts": 0}, "max_attempts"),
])
def test_each_bad_field_is_named(kw, field):
    with pytest.raises(Rad2InputError) as e:
        SyntheticConfig(**kw)
    assert e.value.field == field
    SyntheticConfig(duration_range_s=(1.0, 120.0), dt_s=1.0, max_tracks=2, max_attempts=1)  # the edges are allowed
