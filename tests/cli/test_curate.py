"""``rad2cli/cli/curate.py``: ``rad2 curate``'s options reach the CurateConfig (screening knobs
under ``screen.``) and the recipe's arguments (the recipe stood in for); without a dataset or a
generator it is one line naming the missing one, exit 2."""

from __future__ import annotations

from types import SimpleNamespace

import pandas as pd
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.recipes.curate import CurateConfig

runner = CliRunner()


@pytest.fixture
def calls(stand_in):
    ds = SimpleNamespace(ref="tiny-curated@v1", subsets={"safety/train": [], "safety/eval": []})
    return stand_in("rad2cli.recipes.curate.curate",
                    returns=("cur-1", ds, None, pd.DataFrame({"objective": ["safety"], "clips": [2]})))


def test_defaults_and_the_printed_subsets(calls):
    res = runner.invoke(app, ["curate", "--dataset", "tiny", "--generator", "pre-1"])
    assert res.exit_code == 0, res.output
    (dataset, generator, cfg, kw), = calls
    assert (dataset, generator, cfg, kw["name"], kw["seed"]) == ("tiny", "pre-1", CurateConfig(), None, 0)
    assert "subsets: tiny-curated@v1:safety/train, tiny-curated@v1:safety/eval" in res.stdout


def test_options_reach_the_config_and_its_screen(calls):
    res = runner.invoke(app, ["curate", "--dataset", "tiny", "--generator", "pre-1", "--rollouts", "3", "-M", "6",
                              "-K", "2", "--std-threshold", "0", "--ttc-margin", "1.5", "--rho-min", "0.9",
                              "--rho-max", "1.2", "--objective", "category", "--category-ttc", "2.5",
                              "--eval-clips", "4", "--clips", "10", "--name", "cur", "--seed", "5"])
    assert res.exit_code == 0, res.output
    (_, _, cfg, kw), = calls
    s = cfg.screen
    assert (cfg.rollouts, cfg.candidates, cfg.sample_steps, cfg.eval_clips, cfg.clips) == (3, 6, 2, 4, 10)
    assert (s.std_threshold, s.ttc_margin_s, s.rho_min, s.rho_max, s.objective, s.category_ttc_s) == \
        (0.0, 1.5, 0.9, 1.2, "category", 2.5)
    assert (kw["name"], kw["seed"]) == ("cur", 5)


@pytest.mark.parametrize("args,field", [
    (["--generator", "pre-1"], "dataset"),
    (["--dataset", "tiny"], "generator"),
])
def test_a_missing_source_is_one_line_naming_it(calls, args, field):
    res = runner.invoke(app, ["curate", *args])
    assert res.exit_code == 2 and res.stderr.strip().endswith(f"(field {field})"), res.output
    assert len(res.stderr.strip().splitlines()) == 1 and calls == []
