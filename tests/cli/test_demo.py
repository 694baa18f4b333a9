"""``rad2cli/cli/demo.py``: ``rad2 demo``'s options (and ``--quick``'s budget) reach the
DemoConfig handed to the chain (stood in for); its tables and run ids are printed; bad
clip counts are one line, exit 2."""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.recipes.demo import DemoConfig

runner = CliRunner()


@pytest.fixture
def calls(stand_in):
    t = pd.DataFrame({"planner": ["generator"], "clips": ["all"], "CR": [0.25]})
    return stand_in("rad2cli.recipes.demo.run_demo",
                    returns={"open_loop": t, "closed_loop": t, "dataset": "demo@v1", "pretrain": "pre-1", "eval": "ev-1"})


def test_defaults_are_the_demo_configs(calls):
    res = runner.invoke(app, ["demo"])
    assert res.exit_code == 0, res.output
    (cfg, seed, on_event, _), = calls
    assert cfg == DemoConfig() and seed == 0 and callable(on_event)
    assert "dataset demo@v1; runs: pretrain pre-1, eval ev-1;" in res.stdout
    assert "rad2 view ev-1 --screenshot rollout.png" in res.stdout and "see RL training" not in res.stdout


def test_options_and_quick_reach_the_config(calls):
    res = runner.invoke(app, ["demo", "--clips", "20", "--val-clips", "4", "--epochs", "2", "--max-steps", "5",
                              "-M", "6", "--name", "d2", "--rl-batches", "3", "--seed", "1", "--device", "cpu"])
    assert res.exit_code == 0, res.output
    cfg = calls[-1][0]
    assert (cfg.clips, cfg.val_clips, cfg.epochs, cfg.max_steps, cfg.candidates, cfg.name, cfg.rl_batches,
            cfg.device) == (20, 4, 2, 5, 6, "d2", 3, "cpu")
    res = runner.invoke(app, ["demo", "--quick", "--name", "q"])
    assert res.exit_code == 0, res.output
    cfg = calls[-1][0]
    assert (cfg.clips, cfg.val_clips, cfg.epochs, cfg.max_steps, cfg.rl_batches, cfg.ablate_M, cfg.name) == \
        (64, 12, 1, 20, 2, (4, 8), "q")


@pytest.mark.parametrize("args", [["--clips", "1", "--val-clips", "1"], ["--clips", "10", "--val-clips", "10"],
                                  ["--clips", "10", "--val-clips", "0"]])
def test_bad_clip_counts_are_one_line_exit_2(calls, args):
    res = runner.invoke(app, ["demo", *args])
    assert res.exit_code == 2 and res.stderr.strip().endswith("(field val_clips)") and calls == []
