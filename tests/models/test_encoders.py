import pytest
import torch

from rad2cli.errors import Rad2InputError
from rad2cli.models.encoders import AgentEncoder, MapEncoder, ModelConfig, RouteEncoder, SceneEncoder
from rad2cli.sim.types import BEVConfig, ObsConfig


def test_scene_encoder_shapes(tiny, make_obs):
    cfg, _, obs_cfg, bev_cfg = tiny
    enc = SceneEncoder(cfg, obs_cfg, bev_cfg).eval()
    obs = make_obs(3)
    tok, mask = enc(obs)
    n_route = -(-obs_cfg.route_points // cfg.route_chunk)
    s = (bev_cfg.height_px // 16) * (bev_cfg.width_px // 16) + obs_cfg.num_map + obs_cfg.num_agents + n_route + 1
    assert tok.shape == (3, s, cfg.d_model) and mask.shape == (3, s) and enc.num_tokens == s
    assert mask.dtype == torch.bool and torch.isfinite(tok).all()
    assert (tok[~mask] == 0).all()


def test_default_scene_encoder_token_count():
    enc = SceneEncoder(ModelConfig(), ObsConfig(), BEVConfig())
    assert enc.bev_enc.num_tokens == 64  # 128×128 px → 8×8 patches of 16 px
    assert enc.num_tokens == 64 + 32 + 16 + 4 + 1


def test_padding_does_not_change_outputs(tiny, make_obs, scramble):
    cfg, _, obs_cfg, bev_cfg = tiny
    enc = SceneEncoder(cfg, obs_cfg, bev_cfg).eval()
    obs = make_obs(4, keep=0.5)
    a, ma = enc(obs)
    b, mb = enc(scramble(obs))
    assert torch.equal(ma, mb)
    torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    # Sanity: changing a *valid* entry does change the output.
    obs2 = scramble(obs)
    obs2.map_pts[obs.map_mask] += 5.0
    c, _ = enc(obs2)
    assert not torch.allclose(a, c, atol=1e-4)


def test_individual_encoders_mask_tokens():
    d = 16
    pts = torch.randn(2, 5, 4, 2)
    mask = torch.tensor([[1, 1, 0, 0, 1], [0, 0, 0, 0, 1]], dtype=torch.bool)
    tok = MapEncoder(d)(pts, torch.zeros(2, 5, dtype=torch.long), mask)
    assert tok.shape == (2, 5, d) and (tok[~mask] == 0).all()

    agents = torch.randn(2, 3, 4, 8)
    amask = torch.zeros(2, 3, 4, dtype=torch.bool)
    amask[0, 0, -1] = True
    tok, tmask = AgentEncoder(d, 4)(agents, torch.zeros(2, 3, dtype=torch.long), amask)
    assert tmask.tolist() == [[True, False, False], [False, False, False]] and (tok[~tmask] == 0).all()

    rmask = torch.ones(2, 7, dtype=torch.bool)
    rmask[1, 3:] = False
    tok, tmask = RouteEncoder(d, 7, 3)(torch.randn(2, 7, 2), rmask)
    assert tok.shape == (2, 3, d) and tmask.tolist() == [[True, True, True], [True, False, False]]


def test_config_validation():
    with pytest.raises(Rad2InputError):
        ModelConfig(d_model=30, num_heads=4)
    with pytest.raises(Rad2InputError):
        ModelConfig(sample_steps=0)
    with pytest.raises(Rad2InputError):
        ModelConfig(train_steps=10, sample_steps=20)


def test_observation_shape_is_checked(tiny, make_obs):
    from rad2cli.models.generator import Generator

    gen = Generator(*tiny)
    obs = make_obs(2)
    obs.map_pts = obs.map_pts[:, :-1]
    with pytest.raises(ValueError, match="map_pts"):
        gen.encode_scene(obs)
