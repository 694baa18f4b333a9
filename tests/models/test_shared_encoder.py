"""The discriminator's scene encoder: its own (default, unchanged) or the generator's (shared)."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from rad2cli.errors import Rad2InputError
from rad2cli.models.checkpoint import _tensor_hash, configs_to_json, load_discriminator, save_checkpoint
from rad2cli.models.discriminator import Discriminator
from rad2cli.models.planner import GeneratorPlanner

# Computed with the code before the option existed (main at eee6389): seed 0, TINY configs, pairwise on.
OWN_STATE_HASH = "68ac72ed80ff28c70a27cfdf6a44c932615e03ca7cce953c1331e890fb48696c"
OWN_LOGITS = [[0.14350798726081848, 0.2829360365867615, 0.05003727599978447],
              [0.2738298773765564, 0.19709555804729462, 0.3799181282520294]]


def shared_disc(tiny, seed=0):
    cfg, plan, obs, bev = tiny
    torch.manual_seed(seed)
    return Discriminator(replace(cfg, disc_encoder="shared", disc_pairwise=True), plan, obs, bev).eval()


def test_own_encoder_is_unchanged_bit_for_bit(tiny, make_obs):
    """The default D: the weights for a seed and the scores recorded before the option, bit
    for bit what the pre-change scene encoding gives, and checkpoint configs without the option."""
    from rad2cli.models.discriminator import DiscriminatorScene

    cfg, plan, obs_cfg, bev = tiny
    torch.manual_seed(0)
    disc = Discriminator(replace(cfg, disc_pairwise=True), plan, obs_cfg, bev).eval()
    assert _tensor_hash(disc.state_dict()) == OWN_STATE_HASH
    obs = make_obs(2, seed=3)
    traj = torch.randn(2, 3, disc.num_waypoints, 2, generator=torch.Generator().manual_seed(4)) * 10
    with torch.inference_mode():
        got = disc.logits(obs, traj)
        # the pre-change encode_scene, verbatim in substance
        t_m = disc.map_enc(obs.map_pts, obs.map_kind, obs.map_mask)
        t_a, a_mask = disc.agent_enc(obs.agents, obs.agent_kind, obs.agent_mask)
        t_b = disc.bev_enc(obs.bev)
        m_kv = disc._with_null("map", t_m, obs.map_mask)
        t_am = disc.agent_map(t_a, m_kv[1], keys=m_kv[0]) * a_mask[..., None]
        sets = {"map": m_kv, "bev": disc._with_null("bev", t_b, torch.ones(t_b.shape[:2], dtype=torch.bool)),
                "agent": disc._with_null("agent", t_a, a_mask), "agent_map": disc._with_null("agent_map", t_am, a_mask)}
        old = disc.logits_from_scene(DiscriminatorScene(sets), obs, traj)
    assert torch.equal(got, old)
    torch.testing.assert_close(got, torch.tensor(OWN_LOGITS), rtol=0, atol=1e-5)  # recorded on another build
    assert not disc.shared and "disc_encoder" not in configs_to_json(disc)


def test_shared_reads_the_generators_tokens(tiny, gen, make_obs):
    """A shared D has no scene encoders; its key sets are G's E_scene split by token type
    (known answer: the slices of G's tokens), handed in or computed by the attached G."""
    disc = shared_disc(tiny)
    names = {k.split(".")[0] for k in disc.state_dict()}
    assert not names & {"map_enc", "agent_enc", "bev_enc"} and "ego_enc" in names
    obs = make_obs(3, keep=0.5)
    traj = torch.randn(3, 5, disc.num_waypoints, 2) * 10
    with torch.inference_mode():
        tok, mask = gen.encode_scene(obs)
        scene = disc.encode_scene(obs, (tok, mask))
        nb = gen.encoder.bev_enc.num_tokens
        nm, na = obs.map_mask.shape[1], obs.agent_mask.shape[1]
        assert torch.equal(scene.sets["bev"][0][:, :-1], tok[:, :nb])
        assert torch.equal(scene.sets["map"][0][:, :-1], tok[:, nb:nb + nm])
        assert torch.equal(scene.sets["map"][1][:, :-1], obs.map_mask)
        assert torch.equal(scene.sets["agent"][1][:, :-1], obs.agent_mask.any(-1))
        assert torch.equal(scene.sets["agent"][0][:, :-1], tok[:, nb + nm:nb + nm + na])
        given = disc(obs, traj, tokens=(tok, mask))
        with pytest.raises(RuntimeError, match="attach_encoder"):
            disc(obs, traj)
        attached = disc.attach_encoder(gen)(obs, traj)
    torch.testing.assert_close(given, attached, rtol=0, atol=0)
    with torch.no_grad():  # another generator: other tokens, other scores
        other = shared_disc(tiny)
        other.load_state_dict(disc.state_dict())
        gen2 = type(gen)(*tiny).eval()
        assert not torch.allclose(other.attach_encoder(gen2)(obs, traj), attached)


def test_shared_encoder_is_frozen_for_d(tiny, gen, make_obs):
    """D's loss trains D only: no gradient reaches the generator it reads."""
    disc = shared_disc(tiny).attach_encoder(gen)
    obs = make_obs(2)
    loss = disc.logits(obs, torch.randn(2, 4, disc.num_waypoints, 2) * 10).sum()
    loss.backward()
    assert all(p.grad is None for p in gen.parameters())
    assert disc.head[0].weight.grad is not None and disc.point_mlp[0].weight.grad is not None


def test_shared_checkpoint_and_mismatched_generator(tiny, gen, tmp_path):
    """The choice is stored with D (the tensors have no encoder); a generator of another
    layout is refused with the field named; deepcopy keeps the attached G (not copied)."""
    import copy

    disc = shared_disc(tiny).attach_encoder(gen)
    assert copy.deepcopy(disc)._encoder.gen is gen  # recipes re-attach copies explicitly
    path = save_checkpoint(disc, tmp_path / "d.safetensors")
    back = load_discriminator(path)
    assert back.shared and back.cfg.disc_encoder == "shared" and back._encoder is None
    assert set(back.state_dict()) == set(disc.state_dict())
    cfg, plan, obs_cfg, bev = tiny
    wide = type(gen)(replace(cfg, d_model=cfg.d_model * 2), plan, obs_cfg, bev)
    with pytest.raises(Rad2InputError, match="d_model") as err:
        back.attach_encoder(wide)
    assert err.value.field == "model.d_model" and str(path) in str(err.value)
    with pytest.raises(Rad2InputError, match="disc_encoder"):
        replace(cfg, disc_encoder="theirs")


def test_planner_with_shared_d_encodes_once(tiny, gen, make_obs, monkeypatch):
    """The planner's shared path gives the candidates G samples alone and the scores of D on
    G's tokens, with one scene encoding per decision; an own D still encodes its own."""
    disc = shared_disc(tiny)
    obs = make_obs(3)
    rngs = [np.random.default_rng(i) for i in range(3)]
    planner = GeneratorPlanner(gen, num_candidates=6, discriminator=disc)
    calls = []
    encode = type(gen).encode_scene
    monkeypatch.setattr(type(gen), "encode_scene", lambda self, o: calls.append(1) or encode(self, o))
    cand, scores = planner.plan(obs, None, np.arange(3), rngs)
    assert len(calls) == 1
    monkeypatch.undo()
    with torch.inference_mode():
        noise = planner.noise([np.random.default_rng(i) for i in range(3)], 3)
        want = gen.sample(obs, 6, None, noise=noise)
        want_s = disc(obs, want, tokens=gen.encode_scene(obs))
    np.testing.assert_array_equal(cand, want.numpy().astype(np.float64))
    np.testing.assert_array_equal(scores, want_s.numpy())
    torch.manual_seed(1)  # an own D: the planner's scores are D(obs, candidates), as before the option
    own = Discriminator(replace(tiny[0], disc_pairwise=True), *tiny[1:]).eval()
    cand, scores = GeneratorPlanner(gen, num_candidates=6, discriminator=own).plan(
        obs, None, np.arange(3), [np.random.default_rng(i) for i in range(3)])
    with torch.inference_mode():
        np.testing.assert_array_equal(scores, own(obs, want).numpy())
    np.testing.assert_array_equal(cand, want.numpy().astype(np.float64))
