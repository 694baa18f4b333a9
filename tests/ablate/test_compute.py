"""The inference-compute columns (``rad2cli.ablate.compute``): the ``sampler`` preset's cells
carry best-of-M ADE and decisions/s beside the closed-loop metrics; other grids do not."""

from __future__ import annotations

import json
import math
import shutil

import pandas as pd
from typer.testing import CliRunner

from rad2cli.ablate import grid as g
from rad2cli.ablate.compute import wants_compute
from rad2cli.ablate.summary import COMPUTE_METRICS, TABLE_METRICS, summarize, to_markdown


def test_the_sampler_preset_and_which_grids_are_timed():
    assert g.parse_grids([], "sampler") == (("sample_steps", ("1", "2", "4", "10")),)
    assert wants_compute(g.Cell(("sample_steps=2",))) and wants_compute(g.Cell(("candidates=8", "rl.disc_encoder=shared")))
    assert not wants_compute(g.Cell(("candidates=8",))) and not wants_compute(g.Cell(("rl.h_reuse=4",)))


def test_compute_columns_appear_only_where_measured():
    """Hand-made per-seed rows: with the columns, the summary averages them and the table
    marks minADE lower-better, decisions/s higher-better; without them, nothing changes."""
    base = {"status": "finished", "run": "r", "error": "", **{m: 0.5 for m in TABLE_METRICS}}
    rows = pd.DataFrame([{**base, "cell": "sample_steps=1", "sample_steps": "1", "minADE": 1.0, "decisions_per_s": 300.0},
                         {**base, "cell": "sample_steps=1", "sample_steps": "1", "minADE": 2.0, "decisions_per_s": 100.0},
                         {**base, "cell": "sample_steps=10", "sample_steps": "10", "minADE": 0.5, "decisions_per_s": 50.0}])
    s = summarize(rows, ("sample_steps",))
    assert s["minADE"].tolist() == [1.5, 0.5] and s["decisions_per_s"].tolist() == [200.0, 50.0]
    md = to_markdown(s, ("sample_steps",))
    assert "minADE ↓" in md and "decisions_per_s ↑" in md and "**0.500**" in md and "**200.000 ± 141.421**" in md
    plain = summarize(rows.drop(columns=list(COMPUTE_METRICS)), ("sample_steps",))
    assert not set(COMPUTE_METRICS) & set(plain.columns) and "minADE" not in to_markdown(plain, ("sample_steps",))


def test_the_sampler_preset_on_a_tiny_base(tiny_chain, tmp_path, monkeypatch):
    """Real eval cells (1 clip each): every cell finishes with a positive decisions/s and the
    best-of-M ADE of its own open-loop table (which K is faster is not asserted: on a tiny
    model under a shared CPU's load the ordering is noise)."""
    from rad2cli.cli.main import app

    home = tmp_path / "home"
    shutil.copytree(tiny_chain["home"] / "datasets", home / "datasets")
    shutil.copytree(tiny_chain["home"] / "runs" / tiny_chain["pretrain"], home / "runs" / tiny_chain["pretrain"])
    monkeypatch.setenv("RAD2_HOME", str(home))
    res = CliRunner().invoke(app, ["ablate", "--base", tiny_chain["pretrain"], "--preset", "sampler", "--clips", "1",
                                   "--set", "baselines=", "--set", "record=0", "--set", "candidates=4"])
    assert res.exit_code == 0, res.output
    (abl,) = [p for p in (home / "runs").iterdir() if "-ablate-" in p.name]
    summary = pd.read_parquet(abl / "results" / "ablation.parquet")
    assert summary["sample_steps"].tolist() == ["1", "2", "4", "10"] and summary["failed"].tolist() == [0] * 4
    assert (summary["decisions_per_s"] > 0).all()
    for r in summary.itertuples():
        child = home / "runs" / r.runs
        ol = pd.read_parquet(child / "results" / "open_loop.parquet")
        want = float(ol[ol.planner == "generator best-of-4"]["ADE"].iloc[0])
        assert math.isclose(r.minADE, want) and json.loads((child / "results" / "policy_compute.json").read_text())
    assert "minADE" in (abl / "results" / "ablation.md").read_text()
