"""``benchmarks/real_transfer.py`` (issue 33's sim-to-real report) on a tiny rl run and every
real sample, and ``evaluate(..., discriminator=PATH)``, the hook its supervised-scorer row uses."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.errors import Rad2InputError

_spec = importlib.util.spec_from_file_location(
    "real_transfer", Path(__file__).resolve().parents[2] / "benchmarks" / "real_transfer.py")
real_transfer = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(real_transfer)
TINY = ["--group-size", 2, "-M", 4, "-K", 1, "--clips-per-batch", 2, "--val-clips", 1, "--eval-every", 2,
        "--disc-steps", 1, "--no-baselines", "--filter-std", 0, "--scorer-steps", 3, "--scorer-clips", 2]


@pytest.mark.slow
def test_real_transfer_report(curated, shared_data, monkeypatch, capsys):
    from rad2cli.recipes.evaluate import evaluate

    home = curated["home"]
    monkeypatch.setenv("RAD2_HOME", str(home))
    res = CliRunner().invoke(app, [str(a) for a in ["rl", "--dataset", curated["curated"], "--generator",
                                                    curated["pretrain"], *TINY, "--batches", 1]])
    assert res.exit_code == 0, res.output
    rl = sorted(p.name for p in (home / "runs").iterdir() if "-rl-" in p.name)[-1]
    args = ["--generator", curated["pretrain"], "--rl", rl, "--shared", str(shared_data), "--dataset", "rt-real"]
    assert real_transfer.main(args) == 0
    out = capsys.readouterr().out
    report = json.loads(out[: out.index("\n| source")])
    rows = {(r["source"], r["planner"]): r for r in report["rows"]}
    assert report["clips_per_source"] == {"av2": 1, "av2-sensor": 1, "scenarionet": 6, "womd": 1}
    assert {s for s, _ in rows} == {"av2", "av2-sensor", "scenarionet", "womd", "overall"}
    assert {p for _, p in rows} == set(real_transfer.PLANNERS.values())
    assert rows["overall", "scorer"]["clips"] == 9 and rows["overall", "log_replay"]["CR"] == 0.0
    assert rows["overall", "log_replay"]["ADE"] == 0.0 and rows["overall", "pdm"]["ADE"] is None
    assert "| overall | RAD-2 | 9 |" in out
    ev = json.loads((home / "runs" / report["eval_runs"][1] / "run.json").read_text())
    assert ev["config"]["discriminator"].endswith("scorer.safetensors")
    # the dataset is reused, not ingested again
    assert real_transfer.main(args) == 0 and json.loads(capsys.readouterr().out.split("\n| source")[0])["dataset"] \
        == report["dataset"]
    # bad input: one line, exit 2
    assert real_transfer.main([*args[:2], "--rl", curated["pretrain"], *args[4:]]) == 2
    assert "is not an rl run" in capsys.readouterr().err
    with pytest.raises(Rad2InputError, match="not an rl run"):
        evaluate(curated["pretrain"], "rt-real", discriminator=home / "nothing.safetensors")
    with pytest.raises(Rad2InputError, match="no such discriminator checkpoint"):
        evaluate(rl, "rt-real", discriminator=home / "nothing.safetensors")
