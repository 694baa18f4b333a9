"""Random observations and tiny configs for the model tests."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # repo root, if rad2cli isn't installed

from rad2cli.models.encoders import ModelConfig  # noqa: E402
from rad2cli.models.generator import Generator  # noqa: E402
from rad2cli.sim.types import AGENT_FEATURES, AGENT_KINDS, MAP_TOKEN_KINDS, BEVConfig, Observation, ObsConfig, PlanConfig  # noqa: E402

TINY_MODEL = ModelConfig(d_model=32, num_heads=2, dit_layers=2, fusion_layers=1, train_steps=50, sample_steps=5,
                         num_candidates=8, bev_stem_channels=(8, 16), disc_fusion_hidden=32, route_chunk=4)
TINY_OBS = ObsConfig(num_map=6, map_points=4, num_agents=5, history_steps=3, route_points=8)
TINY_BEV = BEVConfig(height_px=32, width_px=32, ego_row_px=24.0, ego_col_px=16.0)
PLAN = PlanConfig()


def random_obs(batch: int, obs: ObsConfig = TINY_OBS, bev: BEVConfig = BEVConfig(), seed: int = 0,
               keep: float = 0.6) -> Observation:
    """A random Observation; about ``keep`` of map elements / agent steps / route points
    are valid, and every scene has at least one padded entry of each kind."""
    g = torch.Generator().manual_seed(seed)
    B = batch

    def mask(*shape):
        m = torch.rand(*shape, generator=g) < keep
        m.view(B, -1)[:, -1] = False  # guarantee padding to test against
        m.view(B, -1)[:, 0] = True
        return m

    return Observation(
        bev=torch.rand(B, len(bev.channels), bev.height_px, bev.width_px, generator=g),
        map_pts=torch.randn(B, obs.num_map, obs.map_points, 2, generator=g) * 20,
        map_kind=torch.randint(0, len(MAP_TOKEN_KINDS), (B, obs.num_map), generator=g),
        map_mask=mask(B, obs.num_map),
        agents=torch.randn(B, obs.num_agents, obs.history_steps, len(AGENT_FEATURES), generator=g) * 5,
        agent_kind=torch.randint(0, len(AGENT_KINDS), (B, obs.num_agents), generator=g),
        agent_mask=mask(B, obs.num_agents, obs.history_steps),
        route=torch.cumsum(torch.rand(B, obs.route_points, 2, generator=g) * 3, 1),
        route_mask=mask(B, obs.route_points),
        ego=torch.rand(B, 3, generator=g) * torch.tensor([15.0, 2.0, 0.2]),
    )


def scramble_padding(o: Observation, seed: int = 1) -> Observation:
    """Same observation with every padded entry replaced by garbage."""
    g = torch.Generator().manual_seed(seed)
    out = Observation(**{k: getattr(o, k).clone() for k in Observation.__dataclass_fields__})
    pad = ~o.map_mask
    out.map_pts[pad] = torch.randn(out.map_pts[pad].shape, generator=g) * 100
    out.map_kind[pad] = 3
    # an agent that is entirely unobserved is padding; unobserved steps of an agent too
    out.agents[~o.agent_mask] = torch.randn(out.agents[~o.agent_mask].shape, generator=g) * 100
    out.agent_kind[~o.agent_mask.any(-1)] = 2
    out.route[~o.route_mask] = torch.randn(out.route[~o.route_mask].shape, generator=g) * 100
    return out


@pytest.fixture
def tiny():
    """(ModelConfig, PlanConfig, ObsConfig, BEVConfig) for fast tests."""
    return TINY_MODEL, PLAN, TINY_OBS, TINY_BEV


@pytest.fixture
def obs_tiny():
    return random_obs(3, TINY_OBS, TINY_BEV, seed=0)


@pytest.fixture
def make_obs():
    """``make_obs(batch, obs=TINY_OBS, bev=TINY_BEV, seed=0, keep=0.6) -> Observation``."""

    def make(batch: int, obs: ObsConfig = TINY_OBS, bev: BEVConfig = TINY_BEV, seed: int = 0, keep: float = 0.6):
        return random_obs(batch, obs, bev, seed, keep)

    return make


@pytest.fixture
def scramble():
    """``scramble(obs, seed=1)``: the observation with all padded entries randomised."""
    return scramble_padding


@pytest.fixture(autouse=True)
def single_thread():
    """Tiny models gain nothing from intra-op threads, and on a shared, busy CPU an
    OpenMP barrier waiting on a descheduled thread made a 5 s test take 90 s. Restored
    afterwards (the setting is process-wide)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def gen(tiny):
    """A tiny generator whose zero-initialised (adaLN-Zero) layers are perturbed, in eval mode."""
    torch.manual_seed(0)
    g = Generator(*tiny)
    # adaLN-Zero starts as "predict constant velocity"; perturb so tests see a real network.
    with torch.no_grad():
        for p in g.parameters():
            if p.abs().sum() == 0 and p.ndim == 2:
                p.normal_(0, 0.05)
    return g.eval()
