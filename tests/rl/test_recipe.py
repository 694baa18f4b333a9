"""``rad2cli/rl/recipe.py``: RLRecipe's randomness derives from (seed, batch, tag) only, and its
training state round-trips (weights, optimisers, λ, batch, best, buffer, history) through one
file — on a stand-in recipe with tiny networks (the phases run end to end in test_train.py)."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch

from rad2cli.rl.buffer import DecisionBuffer
from rad2cli.rl.recipe import RLRecipe


def _recipe(tmp_path, seed: int = 0) -> types.SimpleNamespace:
    torch.manual_seed(seed)
    gen, disc = torch.nn.Linear(3, 2), torch.nn.Linear(2, 1)
    r = types.SimpleNamespace(gen=gen, disc=disc, disc_opt=torch.optim.AdamW(disc.parameters(), lr=1e-3),
                              gen_opt=torch.optim.AdamW(gen.parameters(), lr=1e-3), lam=-2.0, batch=0,
                              best=-np.inf, buffer=DecisionBuffer(capacity=2), history=[],
                              run=types.SimpleNamespace(checkpoints_dir=tmp_path), saved=[], seed=seed)
    r.save_weights = r.saved.append  # the tag; the checkpoint files are the model module's
    return r


def test_rng_is_a_function_of_seed_batch_and_tag():
    draw = lambda seed, batch, *tag: RLRecipe.rng(types.SimpleNamespace(seed=seed, batch=batch), *tag).random(3)  # noqa: E731
    assert np.array_equal(draw(3, 2, 1), np.random.default_rng([3, 2, 1]).random(3))
    assert np.array_equal(draw(3, 2, 1), draw(3, 2, 1))
    assert not np.array_equal(draw(3, 2, 1), draw(3, 2, 2))
    assert not np.array_equal(draw(3, 2, 1), draw(3, 3, 1))
    assert not np.array_equal(draw(3, 2, 1), draw(4, 2, 1))


def test_training_state_round_trips(tmp_path):
    a = _recipe(tmp_path, seed=0)
    loss = a.gen(torch.ones(1, 3)).sum() + a.disc(torch.ones(1, 2)).sum()
    loss.backward()
    a.gen_opt.step()
    a.disc_opt.step()
    a.lam, a.batch, a.best, a.history = -1.25, 7, 1.5, [{"batch": 7, "val/composite": 1.5}]
    a.buffer.push({"step": np.array([3, 4]), "advantage": np.array([0.5, -0.5], np.float32)})
    RLRecipe.save_state(a)
    assert a.saved == ["last"] and (tmp_path / "training_state.pt").is_file()

    b = _recipe(tmp_path, seed=1)  # other weights, empty buffer
    assert not torch.equal(b.gen.weight, a.gen.weight)
    RLRecipe.load_state(b, tmp_path)
    for m in ("gen", "disc"):
        for k, v in getattr(a, m).state_dict().items():
            assert torch.equal(getattr(b, m).state_dict()[k], v), (m, k)
    assert (b.lam, b.batch, b.best, b.history) == (-1.25, 7, 1.5, a.history)
    assert b.gen_opt.state_dict()["state"][0]["step"] == 1
    assert len(b.buffer) == len(a.buffer) == 2
    got = b.buffer.state()["batches"][0]
    assert np.array_equal(got["step"], [3, 4]) and np.array_equal(got["advantage"], [0.5, -0.5])


def test_state_keys_are_what_load_state_requires():
    assert RLRecipe.STATE_KEYS == ("disc_opt", "gen_opt", "lam", "batch", "best")


def test_a_state_without_a_required_key_is_refused(tmp_path):
    from rad2cli.errors import Rad2InputError
    from rad2cli.models.checkpoint import save_training_state

    save_training_state(tmp_path / "training_state.pt", {"disc_opt": {}, "gen_opt": {}, "lam": 0.0, "batch": 1})
    with pytest.raises(Rad2InputError) as e:
        RLRecipe.load_state(_recipe(tmp_path), tmp_path)
    assert e.value.field == "best" and "training_state.pt" in str(e.value)
