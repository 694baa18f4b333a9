"""Every command that runs the networks puts them on ``--device``.

No GPU here, so the device is faked: ``resolve_device`` hands out torch's "meta" device
(shapes without data) for ``cuda``. A command whose models really went there fails on
the first value read back from them (``.item()`` or the copy back to the CPU), never on
a device mismatch; one that left them on the CPU would succeed, and fail this test."""

from __future__ import annotations

import json

import pytest
import torch
from typer.testing import CliRunner

from rad2cli.cli.main import app

runner = CliRunner()
META_ERRORS = ("Cannot copy out of meta tensor", "cannot be called on meta tensors")


@pytest.fixture
def fake_cuda(monkeypatch):
    import rad2cli.models.device as device

    real = device.resolve_device
    monkeypatch.setattr(device, "resolve_device", lambda name: torch.device("meta") if name != "cpu" else real(name))


@pytest.mark.parametrize("cmd", ["pretrain", "eval", "curate", "rl"])
def test_the_models_run_on_the_chosen_device(cmd, curated, fake_cuda, monkeypatch):
    monkeypatch.setenv("RAD2_HOME", str(curated["home"]))
    pre = curated["pretrain"]
    args = {
        "pretrain": ["pretrain", "--dataset", "tiny", "--max-steps", "1", "--batch-size", "4", "--val-clips", "2",
                     "--model", "d_model=16", "--model", "dit_layers=1"],
        "eval": ["eval", pre, "--clips", "1", "-M", "2", "-K", "1", "--record", "0", "--baseline", "log_replay"],
        "curate": ["curate", "--dataset", "tiny", "--generator", pre, "--clips", "2", "--rollouts", "2", "-M", "2",
                   "-K", "1", "--eval-clips", "1", "--record", "0", "--name", "devcur"],
        "rl": ["rl", "--dataset", curated["curated"], "--generator", pre, "--batches", "1", "--group-size", "2",
               "-M", "2", "-K", "1", "--clips-per-batch", "2", "--val-clips", "1", "--no-baselines",
               "--scorer-steps", "1", "--scorer-clips", "1"],
    }[cmd]
    res = runner.invoke(app, args + ["--device", "cuda"])
    assert res.exit_code != 0 and res.exception is not None, res.output
    assert any(m in str(res.exception) for m in META_ERRORS), repr(res.exception)


def test_runs_record_their_device(curated):
    """The chain's runs (made without --device) say they ran on the CPU."""
    info = json.loads((curated["home"] / "runs" / curated["pretrain"] / "run.json").read_text())
    assert info["config"]["device"] == "cpu"
