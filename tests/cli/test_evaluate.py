"""``rad2cli/cli/evaluate.py``: ``rad2 eval``'s named options, ``--set`` and ``--config`` reach
the EvalConfig and the recipe's arguments (the recipe stood in for); both tables are printed."""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.recipes.evaluate import EvalConfig

runner = CliRunner()


@pytest.fixture
def calls(stand_in):
    table = pd.DataFrame({"planner": ["generator"], "clips": ["all"], "CR": [0.25]})
    return stand_in("rad2cli.recipes.evaluate.evaluate", returns=("eval-1", table, table.assign(CR=0.5)))


def test_defaults_are_the_eval_configs_and_the_run_picks_the_rest(calls):
    res = runner.invoke(app, ["eval", "pre-1"])
    assert res.exit_code == 0, res.output
    (run, datasets, kw), = calls
    assert (run, datasets, kw["clips"], kw["checkpoint"], kw["seed"]) == ("pre-1", None, None, None, 0)
    assert kw["cfg"] == EvalConfig()
    assert "open loop — eval run eval-1" in res.stdout and "closed loop — eval run eval-1" in res.stdout


def test_named_options_and_sets_reach_the_config(calls):
    res = runner.invoke(app, ["eval", "pre-1", "--dataset", "a", "--dataset", "b@v2:safety/eval", "--checkpoint", "last",
                              "--clips", "5", "-M", "6", "-K", "3", "--sampler", "ddim", "--h-reuse", "2",
                              "--agents", "idm", "--baseline", "pdm", "--record", "0", "--seed", "4", "--set", "batch=8"])
    assert res.exit_code == 0, res.output
    (_, datasets, kw), = calls
    cfg = kw["cfg"]
    assert datasets == ["a", "b@v2:safety/eval"] and (kw["clips"], kw["checkpoint"], kw["seed"]) == (5, "last", 4)
    assert (cfg.candidates, cfg.sample_steps, cfg.sampler, cfg.h_reuse, cfg.agents, cfg.baselines, cfg.record,
            cfg.batch) == (6, 3, "ddim", 2, "idm", ("pdm",), 0, 8)


def test_a_config_file_gives_settings_and_its_run_table(calls, tmp_path):
    toml = tmp_path / "config.toml"
    toml.write_text('candidates = 12\n\n[run]\ndataset = ["x"]\nclips = 3\ncheckpoint = "best"\nseed = 9\n')
    res = runner.invoke(app, ["eval", "pre-1", "--config", str(toml), "-M", "16"])  # a flag over the file
    assert res.exit_code == 0, res.output
    (_, datasets, kw), = calls
    assert kw["cfg"].candidates == 16 and datasets == ["x"]
    assert (kw["clips"], kw["checkpoint"], kw["seed"]) == (3, "best", 9)


def test_an_unknown_set_key_is_one_line_exit_2(calls):
    res = runner.invoke(app, ["eval", "pre-1", "--set", "no_such=1"])
    assert res.exit_code == 2 and "no_such" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert calls == []
