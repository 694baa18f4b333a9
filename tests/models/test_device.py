"""--device: names checked, a missing GPU refused in one line, and the models' device
boundary (inputs moved to the model, results back to the caller) checked on torch's
"meta" device, which refuses any op that mixes it with a CPU tensor."""

from __future__ import annotations

import pytest
import torch
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.errors import Rad2InputError
from rad2cli.models.device import check_device_name, resolve_device
from rad2cli.models.discriminator import Discriminator
from rad2cli.models.generator import Generator

NO_CUDA = not torch.cuda.is_available()


@pytest.mark.parametrize("name", ["cpu", "cuda", "cuda:0", "cuda:12"])
def test_device_names_accepted(name):
    check_device_name(name)


@pytest.mark.parametrize("name", ["gpu", "CUDA", "cuda:", "cuda:x", "cuda:-1", "", "cpu ", "mps", None, 0])
def test_bad_device_names_refused(name):
    with pytest.raises(Rad2InputError, match="--device must be cpu, cuda or cuda:N") as e:
        check_device_name(name)
    assert e.value.field == "device"


def test_cpu_resolves():
    assert resolve_device("cpu") == torch.device("cpu")


@pytest.mark.skipif(not NO_CUDA, reason="this machine has a CUDA device")
@pytest.mark.parametrize("name", ["cuda", "cuda:1"])
def test_cuda_without_a_gpu_is_one_line(name):
    with pytest.raises(Rad2InputError) as e:
        resolve_device(name)
    msg = str(e.value)
    assert e.value.field == "device" and "\n" not in msg
    assert msg.startswith(f"--device {name}: ") and "; use --device cpu" in msg


@pytest.mark.skipif(NO_CUDA, reason="needs a CUDA device")
def test_cuda_index_out_of_range():
    n = torch.cuda.device_count()
    with pytest.raises(Rad2InputError, match=f"has {n} CUDA device"):
        resolve_device(f"cuda:{n}")


def _models(tiny, pairwise: bool):
    from dataclasses import replace

    model, plan, obs, bev = tiny
    torch.manual_seed(0)
    return Generator(model, plan, obs, bev), Discriminator(replace(model, disc_pairwise=pairwise), plan, obs, bev)


@pytest.mark.parametrize("pairwise", [False, True])
def test_models_run_whole_on_their_device(tiny, make_obs, pairwise):
    """On "meta" every tensor a model makes itself must be on the model's device: one
    created on the CPU (a missing ``device=``) stops the forward pass."""
    gen, disc = (m.to("meta") for m in _models(tiny, pairwise))
    obs = make_obs(3).to("meta")
    cand = gen.sample(obs, 4, 3, generator=torch.Generator().manual_seed(0))  # noise drawn on the CPU, moved
    assert cand.device.type == "meta" and cand.shape == (3, 4, gen.num_waypoints, 2)
    noise = torch.randn(3, 5, gen.num_waypoints, 2)  # a caller's CPU noise is moved too
    assert gen.sample(obs, noise=noise, num_steps=2).shape == (3, 5, gen.num_waypoints, 2)
    scores = disc(obs, cand)
    assert scores.device.type == "meta" and scores.shape == (3, 4)


@pytest.mark.parametrize("pairwise", [False, True])
def test_cpu_inputs_are_moved_to_the_model_and_results_back(tiny, make_obs, pairwise):
    """A model on another device given CPU tensors computes there and copies its result
    back to the CPU: on "meta" the forward pass goes through and only the copy back (meta
    has no data) raises. Without the move it would fail on the first op instead."""
    gen, disc = (m.to("meta") for m in _models(tiny, pairwise))
    obs = make_obs(2)
    with pytest.raises(NotImplementedError, match="Cannot copy out of meta tensor"):
        gen.sample(obs, 3, 2, generator=torch.Generator().manual_seed(0))
    traj = torch.randn(2, 3, gen.num_waypoints, 2)
    with pytest.raises(NotImplementedError, match="Cannot copy out of meta tensor"):
        disc.logits(obs, traj)
    target = torch.randn(2, gen.num_waypoints, 2)
    # the loss graph runs through on meta; its logged floats (.item()) are the first thing meta refuses
    with pytest.raises(RuntimeError, match=r"item\(\) cannot be called on meta tensors"):
        gen.loss(obs, target, torch.ones(2, gen.num_waypoints, dtype=torch.bool), torch.ones(2),
                 generator=torch.Generator().manual_seed(0))


def test_on_the_cpu_the_boundary_changes_nothing(tiny, make_obs):
    """CPU model, CPU inputs: the same tensors as the same calls without a device (the
    boundary is a no-op), bit for bit."""
    gen, disc = _models(tiny, True)
    obs = make_obs(2)
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    with torch.inference_mode():
        a = gen.sample(obs, 4, 3, generator=g1)
        again = gen.sample(obs.to("cpu"), 4, 3, generator=g2)
        assert torch.equal(a, again) and a.device.type == "cpu"
        s = disc.logits(obs, a)
        assert torch.equal(s, disc.logits_from_scene(disc.encode_scene(obs), obs, a))


runner = CliRunner()


@pytest.mark.skipif(not NO_CUDA, reason="this machine has a CUDA device")
@pytest.mark.parametrize("args", [
    ["pretrain", "--dataset", "nothing-here", "--device", "cuda"],
    ["rl", "--dataset", "nothing-here", "--generator", "no-run", "--batches", "1", "--device", "cuda:0"],
    ["eval", "no-run", "--device", "cuda"],
    ["curate", "--dataset", "nothing-here", "--generator", "no-run", "--device", "cuda"],
    ["demo", "--quick", "--device", "cuda"],
])
def test_cli_refuses_a_missing_gpu_before_anything_else(args, tmp_path, monkeypatch):
    monkeypatch.setenv("RAD2_HOME", str(tmp_path))
    res = runner.invoke(app, args)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert "--device cuda" in lines[0] and "use --device cpu" in lines[0]
    for folder in ("runs", "datasets"):  # no run was started, nothing written
        assert not (tmp_path / folder).exists() or not any((tmp_path / folder).iterdir())


@pytest.mark.parametrize("cmd", [["pretrain", "--dataset", "x"], ["eval", "x"],
                                 ["curate", "--dataset", "x", "--generator", "y"],
                                 ["rl", "--dataset", "x", "--generator", "y", "--batches", "1"], ["demo", "--quick"]])
def test_cli_refuses_a_bad_device_name(cmd, tmp_path, monkeypatch):
    monkeypatch.setenv("RAD2_HOME", str(tmp_path))
    res = runner.invoke(app, cmd + ["--device", "gpu"])
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "--device must be cpu, cuda or cuda:N" in lines[0], res.output
