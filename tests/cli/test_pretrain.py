"""``rad2cli/cli/pretrain.py``: ``rad2 pretrain``'s options reach the PretrainConfig (``--model``
and ``--sampler`` over ``--set``) and the recipe's arguments (the recipe stood in for); bad
counts and a missing dataset are one line, exit 2."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.recipes.pretrain import PretrainConfig

runner = CliRunner()


@pytest.fixture
def calls(stand_in):
    return stand_in("rad2cli.recipes.pretrain.pretrain", returns="pre-1")


def test_defaults_and_the_run_line(calls):
    res = runner.invoke(app, ["pretrain", "--dataset", "tiny"])
    assert res.exit_code == 0, res.output
    (dataset, cfg, kw), = calls
    assert (dataset, cfg, kw["seed"], kw["resume"]) == ("tiny", PretrainConfig(), None, None)
    assert "pretrain run pre-1 (checkpoints in runs/pre-1/checkpoints)" in res.stdout


def test_options_reach_the_config(calls):
    res = runner.invoke(app, ["pretrain", "--dataset", "tiny", "--epochs", "2", "--batch-size", "8", "--lr", "0.01",
                              "--max-steps", "3", "--sample-every", "2", "--val-clips", "4", "--seed", "6",
                              "--set", "model.d_model=48", "--model", "d_model=32", "--sampler", "truncated"])
    assert res.exit_code == 0, res.output
    (_, cfg, kw), = calls
    assert (cfg.epochs, cfg.batch_size, cfg.lr, cfg.max_steps, cfg.sample_every, cfg.val_clips) == (2, 8, 0.01, 3, 2, 4)
    assert cfg.model.d_model == 32 and cfg.model.sampler == "truncated" and kw["seed"] == 6  # --model over --set


@pytest.mark.parametrize("args,needle", [
    ([], "name a dataset with --dataset"),
    (["--dataset", "tiny", "--epochs", "0"], "--epochs must be at least 1"),
    (["--dataset", "tiny", "--batch-size", "0"], "--batch-size must be at least 1"),
    (["--dataset", "tiny", "--model", "width=3"], "width"),
])
def test_bad_input_is_one_line_exit_2(calls, args, needle):
    res = runner.invoke(app, ["pretrain", *args])
    assert res.exit_code == 2 and needle in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.output
    assert calls == []
