import pytest
import torch

from rad2cli.models.discriminator import Discriminator
from rad2cli.models.generator import Generator


@pytest.fixture
def disc(tiny):
    torch.manual_seed(0)
    return Discriminator(*tiny).eval()


def test_scores_shape_range_and_logits(disc, make_obs):
    obs = make_obs(3)
    traj = torch.randn(3, 7, disc.num_waypoints, 2) * 10
    with torch.inference_mode():
        s = disc(obs, traj)
        lg = disc.logits(obs, traj)
    assert s.shape == (3, 7) and ((s >= 0) & (s <= 1)).all()
    torch.testing.assert_close(s, torch.sigmoid(lg))
    with pytest.raises(ValueError, match="traj"):
        disc(obs, traj[:, :, :-1])


def test_candidates_scored_independently(disc, make_obs):
    obs = make_obs(2)
    traj = torch.randn(2, 9, disc.num_waypoints, 2) * 10
    with torch.inference_mode():
        full = disc(obs, traj)
        part = disc(obs, traj[:, 3:5])
    torch.testing.assert_close(part, full[:, 3:5], rtol=0, atol=1e-6)


def test_padding_and_empty_scenes(disc, make_obs, scramble):
    obs = make_obs(3, keep=0.5)
    traj = torch.randn(3, 4, disc.num_waypoints, 2) * 10
    with torch.inference_mode():
        a = disc(obs, traj)
        b = disc(scramble(obs), traj)
        empty = scramble(obs)
        empty.map_mask[:] = False
        empty.agent_mask[:] = False
        c = disc(empty, traj)
    torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    assert torch.isfinite(c).all()  # null tokens: no NaN from an all-padded key set


def test_init_from_generator_copies_encoders(tiny, disc):
    gen = Generator(*tiny)
    disc.init_from_generator(gen)
    for name in ("map_enc", "agent_enc", "bev_enc", "ego_enc"):
        mine, theirs = getattr(disc, name).state_dict(), getattr(gen.encoder, name).state_dict()
        assert mine.keys() == theirs.keys()
        for k in mine:
            assert torch.equal(mine[k], theirs[k]) and mine[k].data_ptr() != theirs[k].data_ptr()


def test_trainable_to_separate_two_classes(tiny, make_obs):
    """Scene-dependent labels: 'good' candidates end within 0.5 m of the route's lateral
    offset c, 'bad' ones 2.5-4 m beside it. D sees the route only through the BEV route
    channel (as in the paper, D has no route encoder)."""
    torch.manual_seed(0)
    disc = Discriminator(*tiny)
    opt = torch.optim.AdamW(disc.parameters(), lr=2e-3)
    t, bev = disc.t_s, disc.bev_cfg
    route_ch = bev.channels.index("route")

    def batch(seed, b=16, m=8):
        obs = make_obs(b, seed=seed)
        g = torch.Generator().manual_seed(seed + 5000)
        c = torch.rand(b, generator=g) * 6 - 3
        obs.bev[:, route_ch] = 0.0
        col = (bev.ego_col_px - c / bev.resolution_m).round().long()
        for i in range(b):
            obs.bev[i, route_ch, : int(bev.ego_row_px), col[i]] = 1.0
        label = (torch.rand(b, m, generator=g) < 0.5).float()
        side = torch.sign(torch.rand(b, m, generator=g) - 0.5)
        off = torch.where(label > 0, torch.rand(b, m, generator=g) - 0.5, side * (2.5 + 1.5 * torch.rand(b, m, generator=g)))
        y = (c[:, None] + off)[..., None] * (t / t[-1]) ** 2
        x = (5 + 5 * torch.rand(b, m, 1, generator=g)) * t
        return obs, torch.stack([x.expand_as(y), y], -1), label

    for step in range(300):
        obs, traj, label = batch(step)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(disc.logits(obs, traj), label)
        opt.zero_grad()
        loss.backward()
        opt.step()
    disc.eval()
    obs, traj, label = batch(10_001, b=32)
    with torch.inference_mode():
        s = disc(obs, traj)
    acc = ((s > 0.5).float() == label).float().mean()
    assert acc > 0.8, float(acc)


def test_pairwise_clearance_sees_a_candidate_meeting_an_agent(tiny, make_obs, scramble, tmp_path):
    """disc_pairwise: the candidate–agent features are masked like the agent tokens, finite
    without agents, and tell a candidate that meets an agent's forecast from one that
    stays clear; the setting survives a checkpoint round trip."""
    from dataclasses import replace

    from rad2cli.models.checkpoint import load_discriminator, save_checkpoint
    from rad2cli.sim.types import AGENT_FEATURES

    cfg, plan, obs_cfg, bev = tiny
    torch.manual_seed(0)
    disc = Discriminator(replace(cfg, disc_pairwise=True), plan, obs_cfg, bev).eval()
    obs = make_obs(2, keep=0.5)
    traj = torch.randn(2, 3, disc.num_waypoints, 2) * 10
    with torch.inference_mode():
        a, b = disc(obs, traj), disc(scramble(obs), traj)
        empty = scramble(obs)
        empty.agent_mask[:] = False
        assert torch.isfinite(disc.pair_clearance(empty, traj)).all() and (disc.pair_clearance(empty, traj) == 0).all()
    torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    # one agent standing 20 m ahead: a candidate through it and one 10 m to the side differ in clearance features
    one = scramble(obs)
    one.agent_mask[:] = False
    one.agent_mask[:, 0, -1] = True
    f = {k: AGENT_FEATURES.index(k) for k in AGENT_FEATURES}
    one.agents[:, 0, -1] = 0.0
    one.agents[:, 0, -1, f["x"]], one.agents[:, 0, -1, f["length"]], one.agents[:, 0, -1, f["width"]] = 20.0, 4.5, 2.0
    t = torch.linspace(2.5, 20.0, disc.num_waypoints)
    through = torch.stack([t, torch.zeros_like(t)], -1)
    aside = torch.stack([t, torch.full_like(t, 10.0)], -1)
    cand = torch.stack([through, aside])[None].expand(2, 2, -1, -1)
    with torch.inference_mode():
        e = disc.pair_clearance(one, cand)
    assert not torch.allclose(e[:, 0], e[:, 1])
    path = tmp_path / "d.safetensors"
    save_checkpoint(disc, path)
    assert load_discriminator(path).cfg.disc_pairwise
