"""``rad2cli/cli/rl.py``: every RLConfig field is an option (the old aliases kept), the values
given reach the config and the recipe's arguments (stood in for), ``--minutes`` alone is the
budget; without a dataset or generator it is one line, exit 2."""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.cli.rl import ALIASES
from rad2cli.rl.config import RLConfig

runner = CliRunner()


@pytest.fixture
def calls(stand_in):
    return stand_in("rad2cli.rl.train.train_rl",
                    returns=("rl-1", None, pd.DataFrame({"method": ["RAD-2"], "safety CR": [0.25]})))


def test_defaults_and_the_printed_headline(calls):
    res = runner.invoke(app, ["rl", "--dataset", "cur", "--generator", "pre-1"])
    assert res.exit_code == 0, res.output
    (dataset, generator, cfg, kw), = calls
    assert (dataset, generator, cfg, kw["seed"], kw["resume"]) == ("cur", "pre-1", RLConfig(), 0, None)
    assert "RL — run rl-1" in res.stdout and "rad2 rl --config runs/rl-1/config.toml" in res.stdout


def test_generated_options_and_aliases_reach_the_config(calls):
    assert ALIASES["candidates"] == ("-M",) and ALIASES["sample_steps"] == ("--steps", "-K")
    res = runner.invoke(app, ["rl", "--dataset", "cur", "--generator", "pre-1", "-M", "8", "-K", "3",
                              "--group-size", "2", "--gamma-safe", "1.5", "--clip-eps", "0.1", "--seed", "3"])
    assert res.exit_code == 0, res.output
    cfg, kw = calls[0][2], calls[0][3]
    assert (cfg.candidates, cfg.sample_steps, cfg.group_size, cfg.gamma_safe_s, cfg.clip_eps, kw["seed"]) == \
        (8, 3, 2, 1.5, 0.1, 3)
    res = runner.invoke(app, ["rl", "--dataset", "cur", "--generator", "pre-1", "--credit", "branch",
                              "--branch-decisions", "64", "--branch-group", "4", "--branch-steps", "20",
                              "--branch-objective", "group", "--ratio-ref", "proximal"])
    assert res.exit_code == 0, res.output
    cfg = calls[1][2]
    assert (cfg.credit, cfg.branch_decisions, cfg.branch_group, cfg.branch_steps, cfg.branch_objective,
            cfg.ratio_ref) == ("branch", 64, 4, 20, "group", "proximal")


def test_minutes_alone_is_the_budget(calls):
    res = runner.invoke(app, ["rl", "--dataset", "cur", "--generator", "pre-1", "--minutes", "2"])
    assert res.exit_code == 0, res.output
    assert (calls[-1][2].batches, calls[-1][2].minutes) == (None, 2.0)
    res = runner.invoke(app, ["rl", "--dataset", "cur", "--generator", "pre-1", "--minutes", "2", "--batches", "5"])
    assert (calls[-1][2].batches, calls[-1][2].minutes) == (5, 2.0)


@pytest.mark.parametrize("args,needle", [
    (["--dataset", "cur"], "give --dataset and --generator"),
    (["--generator", "pre-1"], "give --dataset and --generator"),
    (["--dataset", "cur", "--generator", "pre-1", "--group-size", "1"], "group_size"),
    (["--dataset", "cur", "--generator", "pre-1", "--credit", "branch", "--agents", "idm"], "credit=branch"),
    (["--dataset", "cur", "--generator", "pre-1", "--branch-objective", "group"], "branch_objective"),
    (["--dataset", "cur", "--generator", "pre-1", "--credit", "branch", "--ratio-ref", "proximal"], "ratio_ref"),
])
def test_bad_input_is_one_line_exit_2(calls, args, needle):
    res = runner.invoke(app, ["rl", *args])
    assert res.exit_code == 2 and needle in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.output
    assert calls == []
