"""A run's checkpoints: best before last unless asked, rl runs' generator_* names, the
discriminator beside an rl run's generator, and one line naming the run otherwise."""

from __future__ import annotations

import pytest

from rad2cli.engine.checkpoints import CHECKPOINTS, run_checkpoint, run_discriminator
from rad2cli.errors import Rad2InputError


def _run(tmp_path, *names, command="pretrain"):
    ck = tmp_path / "checkpoints"
    ck.mkdir(parents=True, exist_ok=True)
    for n in names:
        (ck / n).write_bytes(b"x")
    return {"id": "r1", "path": str(tmp_path), "command": command}


def test_best_where_saved_else_last_and_which_when_asked(tmp_path):
    assert CHECKPOINTS == ("best", "last")
    info = _run(tmp_path, "last.safetensors")
    assert run_checkpoint(info).name == "last.safetensors"  # no best saved
    _run(tmp_path, "best.safetensors")
    assert run_checkpoint(info).name == "best.safetensors"
    assert run_checkpoint(info, "last").name == "last.safetensors"


def test_rl_runs_name_their_generators_generator_tag(tmp_path):
    info = _run(tmp_path, "generator_last.safetensors", "generator_best.safetensors", command="rl")
    assert run_checkpoint(info).name == "generator_best.safetensors"
    assert run_checkpoint(info, "last").name == "generator_last.safetensors"


def test_missing_or_unknown_checkpoints_are_one_line_naming_the_run(tmp_path):
    info = _run(tmp_path, "last.safetensors")
    with pytest.raises(Rad2InputError, match="run r1 has no best generator checkpoint"):
        run_checkpoint(info, "best")
    with pytest.raises(Rad2InputError, match="unknown checkpoint 'first'; expected one of best, last"):
        run_checkpoint(info, "first")
    with pytest.raises(Rad2InputError, match="run r1 has no generator checkpoint"):
        run_checkpoint(_run(tmp_path / "empty"))


def test_the_discriminator_beside_an_rl_runs_generator(tmp_path):
    import torch

    from rad2cli.models.checkpoint import save_checkpoint
    from rad2cli.models.discriminator import Discriminator
    from rad2cli.models.encoders import ModelConfig

    pre = _run(tmp_path / "pre", "best.safetensors")
    assert run_discriminator(pre, run_checkpoint(pre)) is None  # a pretrain run has none
    rl = _run(tmp_path / "rl", "generator_last.safetensors", command="rl")
    gen = run_checkpoint(rl, "last")
    with pytest.raises(Rad2InputError, match="rl run r1 has no discriminator checkpoint"):
        run_discriminator(rl, gen)
    torch.manual_seed(0)
    d = Discriminator(ModelConfig(d_model=32, num_heads=2, bev_stem_channels=(8, 16), disc_fusion_hidden=32))
    save_checkpoint(d, gen.with_name("discriminator_last.safetensors"))
    loaded = run_discriminator(rl, gen)
    assert not loaded.training  # ready for inference
    assert all(torch.equal(a, b) for a, b in zip(d.state_dict().values(), loaded.state_dict().values()))
