import dataclasses
import math

import pytest
import torch

from rad2cli.errors import Rad2InputError
from rad2cli.models.generator import Generator, cosine_alpha_bar, ddim_timesteps


def seeded(seed=0):
    return torch.Generator().manual_seed(seed)


def test_schedule():
    ab = cosine_alpha_bar(100)
    assert ab.shape == (100,) and (ab[1:] < ab[:-1]).all() and ab[-1] < 1e-6 and ab[0] > 0.99
    assert ddim_timesteps(100, 10) == [99, 89, 79, 69, 59, 49, 39, 29, 19, 9]
    assert ddim_timesteps(100, 1) == [99] and ddim_timesteps(100, 100) == list(range(99, -1, -1))


def test_sample_shapes_and_determinism(gen, make_obs):
    obs = make_obs(3)
    with torch.inference_mode():
        a = gen.sample(obs, 5, generator=seeded(7))
        b = gen.sample(obs, 5, generator=seeded(7))
        c = gen.sample(obs, 5, generator=seeded(8))
    assert a.shape == (3, 5, gen.num_waypoints, 2) and torch.isfinite(a).all()
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_m1_and_m64_same_weights_and_candidate_independence(gen, make_obs):
    obs = make_obs(2)
    with torch.inference_mode():
        one = gen.sample(obs, 1, generator=seeded(3))
        many = gen.sample(obs, 64, generator=seeded(3))
        noise = gen.initial_noise(2, 64, seeded(3))
        explicit = gen.sample(obs, noise=noise)
        subset = gen.sample(obs, noise=noise[:, 10:13])
    assert one.shape == (2, 1, gen.num_waypoints, 2) and many.shape == (2, 64, gen.num_waypoints, 2)
    # candidate m's noise (and so its sample) does not depend on M
    torch.testing.assert_close(one[:, 0], many[:, 0], rtol=0, atol=1e-5)
    torch.testing.assert_close(explicit, many, rtol=0, atol=1e-6)
    torch.testing.assert_close(subset, many[:, 10:13], rtol=0, atol=1e-5)
    assert many.std(1).mean() > 1e-3  # candidates differ


def test_padding_does_not_change_samples(gen, make_obs, scramble):
    obs = make_obs(3, keep=0.5)
    with torch.inference_mode():
        a = gen.sample(obs, 4, generator=seeded(1))
        b = gen.sample(scramble(obs), 4, generator=seeded(1))
    torch.testing.assert_close(a, b, rtol=0, atol=1e-5)


def test_sampling_argument_validation(gen, make_obs):
    obs = make_obs(1)
    for m in (0, 1025):
        with pytest.raises(Rad2InputError, match="num_candidates"):
            gen.sample(obs, m)
    for k in (0, gen.cfg.train_steps + 1):
        with pytest.raises(Rad2InputError, match="num_steps"):
            gen.sample(obs, 2, num_steps=k)
    with torch.inference_mode():
        assert gen.sample(obs, 2, num_steps=1).shape[1] == 2
        assert torch.isfinite(gen.sample(obs, 2, num_steps=gen.cfg.train_steps)).all()


def test_loss_respects_target_mask_and_backprops(tiny, make_obs):
    gen = Generator(*tiny)
    obs = make_obs(4)
    tgt = torch.randn(4, gen.num_waypoints, 2) * 3
    mask = torch.ones(4, gen.num_waypoints, dtype=torch.bool)
    mask[:, 5:] = False
    loss, logs = gen.loss(obs, tgt, mask, generator=seeded(0))
    tgt2 = tgt.clone()
    tgt2[:, 5:] += 100.0
    loss2, _ = gen.loss(obs, tgt2, mask, generator=seeded(0))
    assert torch.allclose(loss, loss2) and set(logs) >= {"loss", "mse_m2"}
    loss.backward()
    grads = [p.grad for p in gen.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    ft, _ = gen.finetune_loss(obs, tgt, mask, weight=torch.tensor([1.0, 0.0, 1.0, 1.0]))
    assert ft.ndim == 0 and torch.isfinite(ft)


def toy_batch(make_obs, gen, batch, seed):
    """Known answer from the observation: constant acceleration a = ego accel along x
    (x = v·t + a·t²/2) and a lateral move to the route's constant offset c
    (y = c · (t/H)²)."""
    obs = make_obs(batch, seed=seed, keep=0.8)
    g = seeded(seed + 10_000)
    c = torch.rand(batch, generator=g) * 6 - 3
    v = torch.rand(batch, generator=g) * 8 + 2
    a = torch.rand(batch, generator=g) * 3 - 1.5
    obs.ego = torch.stack([v, a, torch.zeros_like(v)], -1)
    pr = obs.route.shape[1]
    obs.route = torch.stack([torch.arange(pr).float().expand(batch, pr) * 2.5, c[:, None].expand(batch, pr)], -1)
    obs.route_mask[:] = True
    t = gen.t_s
    target = torch.stack([v[:, None] * t + 0.5 * a[:, None] * t**2, c[:, None] * (t / t[-1]) ** 2], -1)
    return obs, target


def test_learning_check_toy_problem(tiny, make_obs):
    torch.manual_seed(0)
    cfg = dataclasses.replace(tiny[0], il_draws_per_scene=8)
    gen = Generator(cfg, *tiny[1:])
    opt = torch.optim.AdamW(gen.parameters(), lr=3e-3)
    g = seeded(0)
    losses = []
    for step in range(200):
        obs, target = toy_batch(make_obs, gen, 32, seed=step)  # fresh scenes each step
        loss, _ = gen.loss(obs, target, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    first, last = sum(losses[:10]) / 10, sum(losses[-10:]) / 10
    assert last < 0.1 * first, (first, last)

    gen.eval()
    obs, target = toy_batch(make_obs, gen, 32, seed=999)  # unseen scenes
    with torch.inference_mode():
        samples = gen.sample(obs, 8, generator=seeded(1))
    lat_err = (samples[..., -1, 1] - target[:, None, -1, 1]).abs().mean()
    lon_err = (samples[..., -1, 0] - target[:, None, -1, 0]).abs().mean()
    # errors of the constant-velocity prior (what an untrained generator outputs)
    lat_base = target[:, -1, 1].abs().mean()
    lon_base = (target[:, -1, 0] - obs.ego[:, 0] * gen.t_s[-1]).abs().mean()
    assert lat_err < 0.3 * lat_base, (float(lat_err), float(lat_base))
    assert lon_err < 0.3 * lon_base, (float(lon_err), float(lon_base))


# ---------------------------------------------------------------------------- samplers


def perturbed(gen):
    with torch.no_grad():  # adaLN-Zero layers start at 0: perturb so the network is not the identity
        for p in gen.parameters():
            if p.abs().sum() == 0 and p.ndim == 2:
                p.normal_(0, 0.05)
    return gen.eval()


def test_default_sampler_is_unchanged(make_obs):
    """The default model (DDIM, K = 10) gives the samples and the loss recorded from the code
    before the truncated sampler existed (same seeds), and bit for bit what the old loop gives."""
    from rad2cli.sim.types import BEVConfig, ObsConfig

    torch.manual_seed(0)
    gen = perturbed(Generator())
    assert gen.cfg.sampler == "ddim" and gen.cfg.sample_steps == 10 and "anchors" not in gen.state_dict()
    obs = make_obs(2, ObsConfig(), BEVConfig(), seed=5)
    with torch.inference_mode():
        s = gen.sample(obs, 4, generator=seeded(11))
    recorded_last = [14.70035, 1.41991, 17.4981, 1.06584, 9.90757, 3.01331, 19.05207, -1.12948, 26.03152, 2.59397,
                     23.01044, 1.23799, 25.28263, 0.5022, 24.13062, 0.84078]
    recorded_first = [1.21793, 0.04039, 2.07957, 0.10902, 3.81861, -0.84274, 6.65326, -0.24762, 5.86642, -0.68563,
                      7.0771, 1.71177, 8.72459, -0.74909, 14.70035, 1.41991]
    torch.testing.assert_close(s[:, :, -1].flatten(), torch.tensor(recorded_last), rtol=0, atol=2e-4)
    torch.testing.assert_close(s[0, 0].flatten(), torch.tensor(recorded_first), rtol=0, atol=2e-4)
    with torch.inference_mode():  # the pre-change sampling loop, verbatim in substance
        ctx = gen.scene_context(obs)
        z = gen.initial_noise(2, 4, seeded(11))
        steps = ddim_timesteps(gen.cfg.train_steps, 10)
        for i, t in enumerate(steps):
            x0 = gen.predict_x0(ctx, z, torch.full((2, 1), t, dtype=torch.long)).clamp(-5.0, 5.0)
            if i == len(steps) - 1:
                z = x0
                break
            ab, ab_next = gen.alpha_bar[t], gen.alpha_bar[steps[i + 1]]
            eps = (z - ab.sqrt() * x0) / (1 - ab).sqrt()
            z = ab_next.sqrt() * x0 + (1 - ab_next).sqrt() * eps
        old = gen.denormalise(z, obs.ego)
    assert torch.equal(s, old)
    gen.train()
    tgt = torch.randn(2, gen.num_waypoints, 2, generator=seeded(2)) * 3
    loss, _ = gen.loss(obs, tgt, generator=seeded(4))
    assert float(loss.detach()) == pytest.approx(37.556209564208984, rel=1e-5)


def truncated_gen(tiny, **kw):
    torch.manual_seed(0)
    cfg = dataclasses.replace(tiny[0], sampler="truncated", num_anchors=3, trunc_step=6, trunc_sample_steps=2, **kw)
    gen = perturbed(Generator(cfg, *tiny[1:]))
    with torch.no_grad():  # three distinct anchors: straight, veer left, brake
        gen.anchors.zero_()
        gen.anchors[1, :, 1] = 1.0
        gen.anchors[2, :, 0] = -1.0
    return gen


def test_truncated_loss_by_hand(tiny, make_obs, monkeypatch):
    """t ~ U{0..t_trunc}, z_t = √ᾱ a* + √(1-ᾱ) ε around the nearest anchor, MSE of x0̂ to z0."""
    gen = truncated_gen(tiny, il_draws_per_scene=2, anchor_cls_weight=0.5)
    obs = make_obs(2)
    tp = gen.num_waypoints
    z0 = torch.zeros(2, tp, 2)
    z0[0, :, 1] = 0.8  # nearest anchor 1 (veer left)
    z0[1, :, 0] = -1.2  # nearest anchor 2 (brake); its masked waypoints must not matter
    mask = torch.ones(2, tp, dtype=torch.bool)
    mask[1, -2:] = False
    target = gen.denormalise(z0[:, None], obs.ego)[:, 0]
    target[1, -2:] += 50.0
    assert gen.nearest_anchor(z0, mask).tolist() == [1, 2]
    seen = {}

    def fake_x0(ctx, z_t, t):
        seen["z_t"], seen["t"] = z_t.clone(), t.clone()
        return torch.full_like(z_t, 0.5)

    monkeypatch.setattr(gen, "predict_x0", fake_x0)
    logits = torch.tensor([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0]])  # the anchor classifier's answer, by hand
    monkeypatch.setattr(gen, "anchor_logits", lambda ctx: logits)
    loss, logs = gen.loss(obs, target, mask, generator=seeded(3))
    g = seeded(3)
    t = torch.randint(0, 7, (2, 2), generator=g)
    eps = torch.randn(2, 2, tp, 2, generator=g)
    assert torch.equal(seen["t"], t) and int(t.max()) <= 6
    ab = gen.alpha_bar[t][..., None, None]
    want = ab.sqrt() * gen.anchors[torch.tensor([1, 2])][:, None] + (1 - ab).sqrt() * eps
    torch.testing.assert_close(seen["z_t"], want)
    # per scene: mean over supervised points of (0.5 - z0)²; scene 1's masked points dropped (target = CV there)
    s0 = ((0.5 - 0.0) ** 2 + (0.5 - 0.8) ** 2) / 2
    s1 = ((0.5 + 1.2) ** 2 + (0.5 - 0.0) ** 2) / 2
    # plus 0.5 × cross-entropy of the classifier against the nearest anchors 1 and 2
    ce0 = -math.log(math.e / (2 + math.e))
    ce1 = -math.log(1 / (math.e ** 2 + 2))
    assert logs["anchor_ce"] == pytest.approx((ce0 + ce1) / 2, rel=1e-5)
    assert float(loss) == pytest.approx((s0 + 0.5 * ce0 + s1 + 0.5 * ce1) / 2, rel=1e-5)


def test_truncated_sampling_starts_from_noisy_anchors(tiny, make_obs):
    from rad2cli.models.generator import truncated_timesteps

    assert truncated_timesteps(10, 2) == [10, 5] and truncated_timesteps(10, 1) == [10]
    assert truncated_timesteps(9, 10) == list(range(9, -1, -1))
    gen = truncated_gen(tiny)
    obs = make_obs(2)
    noise = gen.initial_noise(2, 5, seeded(1))
    ctx = gen.scene_context(obs)
    ab = gen.alpha_bar[6]

    def one_step(idx):  # K = 1 by hand: x0 of the noisy anchors at t_trunc
        z = ab.sqrt() * gen.anchors[idx] + (1 - ab).sqrt() * noise
        return gen.denormalise(gen.predict_x0(ctx, z, torch.full((2, 1), 6)).clamp(-5, 5), obs.ego)

    with torch.inference_mode():
        out = gen.sample(obs, noise=noise, num_steps=1, anchor_draw="uniform")
        torch.testing.assert_close(out, one_step(torch.tensor([0, 1, 2, 0, 1])), rtol=0, atol=1e-5)  # M ≥ N_a: repeat
        # learned: the classifier's prior (made 0.6/0.2/0.2 here), spread by the keys' first column
        with torch.no_grad():
            gen.anchor_head[-1].weight.zero_()
            gen.anchor_head[-1].bias.copy_(torch.log(torch.tensor([0.6, 0.2, 0.2])))
        keys = torch.tensor([[0.5, 0.0, 0.0], [0.1, 0.0, 0.0]])
        out = gen.sample(obs, noise=noise, num_steps=1, anchor_keys=keys)
        want = one_step(torch.tensor([[0, 0, 0, 1, 2], [0, 0, 0, 1, 2]]))  # 3, 1, 1 candidates either way
        torch.testing.assert_close(out, want, rtol=0, atol=1e-5)
        two = gen.sample(obs, 5, generator=seeded(1))  # default: the truncated sampler's K = 2
        assert torch.equal(two, gen.sample(obs, 5, generator=seeded(1), sampler="truncated", num_steps=2))
        sub = gen.sample(obs, 2, generator=seeded(1), anchor_draw="uniform")  # M < N_a: a seeded subset
        assert sub.shape == (2, 2, gen.num_waypoints, 2) and torch.isfinite(sub).all()
    with pytest.raises(Rad2InputError, match="field anchor_draw"):
        gen.sample(obs, 2, anchor_draw="top")
    with pytest.raises(Rad2InputError, match="num_steps"):
        gen.sample(obs, 2, num_steps=8)  # K ≤ trunc_step + 1
    with pytest.raises(Rad2InputError, match="pretrained for the truncated sampler.*field sampler"):
        gen.sample(obs, 2, sampler="ddim")
    with pytest.raises(Rad2InputError, match="without anchors.*field sampler"):
        Generator(*tiny).sample(obs, 2, sampler="truncated")
    with pytest.raises(Rad2InputError, match="field sampler"):
        gen.sample(obs, 2, sampler="ddpm")


def test_truncated_config_checks(tiny):
    from rad2cli.models.encoders import ModelConfig

    assert ModelConfig(train_steps=5, sample_steps=5).sampler == "ddim"  # truncation fields unchecked for ddim
    for kw, field in (({"sampler": "x"}, "sampler"), ({"trunc_step": 100}, "trunc_step"),
                      ({"anchor_draw": "top"}, "anchor_draw"), ({"anchor_cls_weight": -1.0}, "anchor_cls_weight"),
                      ({"trunc_sample_steps": 12}, "trunc_sample_steps"), ({"num_anchors": 0}, "num_anchors")):
        with pytest.raises(Rad2InputError, match=f"field {field}"):
            ModelConfig(**{"sampler": "truncated", **kw})


def test_truncated_checkpoint_round_trip(tiny, make_obs, tmp_path):
    from rad2cli.models.checkpoint import load_generator, save_checkpoint

    gen = truncated_gen(tiny)
    path = save_checkpoint(gen, tmp_path / "g.safetensors")
    back = load_generator(path)
    assert back.cfg == gen.cfg and torch.equal(back.anchors, gen.anchors)
    obs = make_obs(2)
    with torch.inference_mode():
        assert torch.equal(back.sample(obs, 4, generator=seeded(2)), gen.sample(obs, 4, generator=seeded(2)))
    with pytest.raises(Rad2InputError, match=f"file {path}.*field sampler"):
        back.check_sampling_args(4, None, "ddim")
