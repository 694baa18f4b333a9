"""The simulator's shared contracts: planning and raster geometry defaults, and the batched
Observation's selection, concatenation and device moves."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from rad2cli.sim.types import (
    AGENT_FEATURES, AGENT_KINDS, BEV_CHANNELS, KNOWN_BEV_CHANNELS, MAP_TOKEN_KINDS, OPTIONAL_BEV_CHANNELS, BEVConfig,
    Observation, ObsConfig, PlanConfig,
)


def test_plan_and_raster_geometry_defaults():
    assert PlanConfig().num_waypoints == 8  # 4 s at 0.5 s
    assert PlanConfig(horizon_s=3.0, waypoint_dt_s=0.25).num_waypoints == 12
    assert PlanConfig(horizon_s=1.0, waypoint_dt_s=0.3).num_waypoints == 3  # rounded
    b = BEVConfig()
    res = b.resolution_m
    # 48 m ahead, 16 m behind, 32 m each side
    assert (b.ego_row_px * res, (b.height_px - b.ego_row_px) * res, b.ego_col_px * res,
            (b.width_px - b.ego_col_px) * res) == (48.0, 16.0, 32.0, 32.0)
    assert b.channels == BEV_CHANNELS and len(BEV_CHANNELS) == 8
    assert KNOWN_BEV_CHANNELS == BEV_CHANNELS + OPTIONAL_BEV_CHANNELS == BEV_CHANNELS + ("signal_stop",)
    o = ObsConfig()
    assert (o.num_map, o.map_points, o.num_agents, o.history_steps, o.route_points) == (32, 10, 16, 11, 20)
    assert len(AGENT_FEATURES) == 8 and AGENT_KINDS[0] == "vehicle" and "crosswalk" in MAP_TOKEN_KINDS
    for cfg in (PlanConfig(), BEVConfig(), ObsConfig()):
        with pytest.raises(dataclasses.FrozenInstanceError):
            cfg.__setattr__(dataclasses.fields(cfg)[0].name, 1)


def _obs(B, fill):
    sizes = {"bev": (B, 2, 4, 4), "map_pts": (B, 3, 2, 2), "map_kind": (B, 3), "map_mask": (B, 3),
             "agents": (B, 2, 3, 8), "agent_kind": (B, 2), "agent_mask": (B, 2, 3), "route": (B, 4, 2),
             "route_mask": (B, 4), "ego": (B, 3)}
    return Observation(**{k: torch.arange(B, dtype=torch.float32).reshape(-1, *[1] * (len(s) - 1)).expand(s) + fill
                          for k, s in sizes.items()})


def test_observation_index_cat_and_to():
    a, b = _obs(3, 0.0), _obs(2, 10.0)
    both = Observation.cat([a, b])
    assert both.batch_size == 5
    assert both.ego[:, 0].tolist() == [0.0, 1.0, 2.0, 10.0, 11.0] and both.agents.shape == (5, 2, 3, 8)
    sel = both.index(torch.tensor([4, 0]))
    assert sel.batch_size == 2 and sel.route[:, 0, 0].tolist() == [11.0, 0.0] and sel.bev.shape == (2, 2, 4, 4)
    mask = both.index(both.ego[:, 0] >= 10)
    assert mask.map_kind[:, 0].tolist() == [10.0, 11.0]
    assert both.index(slice(1, 3)).ego[:, 0].tolist() == [1.0, 2.0]
    moved = a.to("cpu")
    assert all(torch.equal(getattr(moved, f.name), getattr(a, f.name)) for f in dataclasses.fields(Observation))
