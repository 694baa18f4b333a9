"""``rad2cli/cli/sim.py``: ``rad2 sim run``'s options reach the SimConfig handed to the recipe
(the recipe stood in for), its table is printed; bad input is one line, exit 2."""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.sim import defaults

runner = CliRunner()


@pytest.fixture
def calls(stand_in):
    table = pd.DataFrame({"planner": ["pdm"], "clips": ["all"], "CR": [0.125]})
    return stand_in("rad2cli.recipes.simulate.simulate", returns=("sim-run-1", table, None))


def test_defaults_reach_the_config(calls):
    res = runner.invoke(app, ["sim", "run", "--dataset", "tiny"])
    assert res.exit_code == 0, res.output
    (dataset, cfg, kw), = calls
    assert dataset == "tiny" and kw["seed"] == 0
    assert (cfg.planners, cfg.clips, cfg.scenario, cfg.record, cfg.batch) == (("pdm",), None, None, 8, 64)
    assert (cfg.env.h_reuse, cfg.env.agents, cfg.env.replan_ttc_s) == (defaults.H_REUSE, defaults.AGENTS, None)
    assert "closed loop — run sim-run-1" in res.stdout and "0.125" in res.stdout


def test_options_reach_the_config(calls):
    res = runner.invoke(app, ["sim", "run", "--dataset", "tiny@v1", "--planner", "log_replay", "--planner", "pdm",
                              "--clips", "3", "--scenario", "lead_brake", "--h-reuse", "2", "--agents", "idm",
                              "--replan-ttc", "1.5", "--seed", "7", "--record", "0", "--batch", "4", "--workers", "3"])
    assert res.exit_code == 0, res.output
    (dataset, cfg, kw), = calls
    assert dataset == "tiny@v1" and kw["seed"] == 7
    assert (cfg.planners, cfg.clips, cfg.scenario, cfg.record, cfg.batch) == (("log_replay", "pdm"), 3, "lead_brake", 0, 4)
    assert (cfg.env.h_reuse, cfg.env.agents, cfg.env.replan_ttc_s, cfg.execution.workers) == (2, "idm", 1.5, 3)


@pytest.mark.parametrize("args,needle", [
    (["--h-reuse", "0"], "h_reuse"),
    (["--agents", "ghosts"], "agents"),
    (["--device", "cuda"], "No such option"),  # baselines have no networks: no --device
])
def test_bad_input_is_one_line_exit_2(calls, args, needle):
    res = runner.invoke(app, ["sim", "run", "--dataset", "tiny", *args])
    assert res.exit_code == 2 and needle in res.stderr, res.output
    assert calls == []
