"""``rad2 ablate`` (``rad2cli/cli/ablate.py``): bad input is one line and exit 2 before any run, and
end to end on a tiny pretrain run (cells are ordinary eval runs; a second call reuses them)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rad2cli.ablate.grid import parse_grids

runner = CliRunner()


def _rad2(*args):
    from rad2cli.cli.main import app

    return runner.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("args,needle", [
    (["ablate", "--grid", "candidates=2"], "--base"),
    (["ablate", "--base", "nope", "--grid", "width=2,4"], "unknown key 'width'"),
    (["ablate", "--base", "nope", "--grid", "candidates=2,x"], "candidates: 'x' is not a valid int"),
    (["ablate", "--base", "nope", "--grid", "rl.group_size=2,x"], "group_size: 'x' is not a valid int"),
    (["ablate", "--base", "nope", "--grid", "candidates=2", "--set", "bogus=1"], "unknown key 'bogus'"),
    (["ablate", "--base", "nope", "--grid", "candidates=2"], "unknown run 'nope'"),
    (["ablate", "--base", "nope", "--preset", "M"], "unknown run 'nope'"),  # the preset parsed, then the run looked up
    (["ablate", "--base", "nope", "--preset", "entropy"], "unknown run 'nope'"),  # an rl preset too
    (["ablate", "--resume", "nope"], "unknown run 'nope'"),
    (["ablate", "--base", "nope", "--grid", "candidates=2", "--clips-group", "hard"], "--clips-group"),
    (["ablate", "--base", "nope", "--grid", "candidates=2", "--set", "rl.group_size=2"], "applies to rl cells"),
])
def test_cli_bad_input_is_one_line_exit_2(rad2_home, args, needle):
    res = _rad2(*args)
    lines = [l for l in res.stderr.splitlines() if l.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and needle in lines[0], res.output


@pytest.mark.parametrize("args,needle", [
    (["--ray-address", "127.0.0.1:6379"], "--ray-address needs --backend ray"),
    (["--backend", "local", "--ray-address", "auto"], "--ray-address needs --backend ray"),
    (["--backend", "dask"], "--backend must be one of local, ray, not 'dask'"),
    (["--backend", "ray", "--workers", "0"], "--workers must be at least 1"),
    (["--backend", "ray", "--set", "backend=ray"], "drop --set backend"),
])
def test_cli_backend_options_bad_input_is_one_line_exit_2(rad2_home, args, needle):
    res = _rad2("ablate", "--base", "nope", "--grid", "candidates=2", *args)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and needle in lines[0], res.output
    assert not (rad2_home / "runs").exists() or not list((rad2_home / "runs").glob("**/*-ablate-*"))


def test_cli_base_without_generator_is_bad_input(rad2_home, base_run):
    res = _rad2("ablate", "--base", base_run, "--grid", "candidates=2")
    assert res.exit_code == 2 and "has no generator checkpoint" in res.stderr, res.output
    from rad2cli.tracking.runs import list_runs

    assert list_runs(command="ablate") == []  # nothing half-written


def test_cli_end_to_end_on_a_tiny_pretrain_run(rad2_home):
    res = _rad2("ingest", "synthetic", "--clips", 6, "--seed", 3, "--name", "tiny", "--workers", 1)
    assert res.exit_code == 0, res.output
    res = _rad2("pretrain", "--dataset", "tiny", "--epochs", 1, "--max-steps", 2, "--batch-size", 8, "--val-clips", 2,
                "--model", "d_model=32", "--model", "num_heads=2", "--model", "dit_layers=1", "--model", "bev_stem_channels=8,16")
    assert res.exit_code == 0, res.output
    pre = sorted((rad2_home / "runs").glob("*-pretrain-*"))[-1].name
    res = _rad2("ablate", "--base", pre, "--grid", "candidates=2,4", "--clips", 2, "--set", "baselines=",
                "--set", "record=0", "--set", "sample_steps=2")
    assert res.exit_code == 0, res.output
    assert "candidates" in res.stdout and "EP@1.0" in res.stdout and "0 reused" in res.stdout
    (abl,) = sorted((rad2_home / "runs").glob("*-ablate-*"))
    s = pd.read_parquet(abl / "results" / "ablation.parquet")
    assert s["candidates"].tolist() == ["2", "4"] and s["failed"].tolist() == [0, 0]
    # each cell is an ordinary eval run whose table gives the summary's numbers
    for r in s.itertuples():
        cl = pd.read_parquet(rad2_home / "runs" / r.runs / "results" / "closed_loop.parquet")
        row = cl[(cl.planner == "generator") & (cl.clips == "all")].iloc[0]
        assert r.CR == pytest.approx(row["CR"])
        assert np.isclose(s.loc[r.Index, "EP@1.0"], row["EP@1.0"])
        info = json.loads((rad2_home / "runs" / r.runs / "run.json").read_text())
        assert info["config"]["candidates"] == int(r.candidates) and info["parents"]["runs"] == [abl.name, pre]
    assert (abl / "recording.rrd").is_file() and (abl / "plots" / "CR.png").is_file()
    # run again: both cells reused, nothing evaluated
    res = _rad2("ablate", "--base", pre, "--grid", "candidates=2,4", "--clips", 2, "--set", "baselines=",
                "--set", "record=0", "--set", "sample_steps=2")
    assert res.exit_code == 0 and "2 reused" in res.stdout, res.output
    assert len(list((rad2_home / "runs").glob("*-eval-*"))) == 2
    # --preset M parses (the grid it would run is checked before anything starts)
    assert parse_grids([], "M")[0][1] == ("8", "16", "32", "64", "128")
