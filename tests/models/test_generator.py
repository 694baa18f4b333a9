import dataclasses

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
