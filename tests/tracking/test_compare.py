"""compare: differing config keys, parents, final metrics with the better value marked."""

from __future__ import annotations

import csv
import io
import json

import pandas as pd
import pytest

from fake_runs import make_run
from rad2cli.errors import Rad2InputError
from rad2cli.tracking.compare import best_of, compare_runs, direction, to_csv, to_json, to_markdown
from rad2cli.tracking.runs import find_run

DIRS = {"CR": False, "Safety@1": True, "ADE": False}


@pytest.fixture
def two_runs(tmp_path):
    cl_a = pd.DataFrame({"planner": ["pdm", "gen"], "clips": ["all", "all"], "n": [4, 4], "CR": [0.25, 0.5],
                         "Safety@1": [0.5, 0.75]})
    cl_b = pd.DataFrame({"planner": ["pdm"], "clips": ["all"], "n": [4], "CR": [0.0], "Safety@1": [0.5]})
    rollouts = pd.DataFrame({"clip_id": [f"c{i}" for i in range(100)], "reward": range(100)})
    make_run(tmp_path, "ra", "eval", config={"lr": 1e-3, "model": {"dim": 64}, "same": "x", "only_a": 1},
             parents={"datasets": ["demo@v1"], "runs": ["pre1"]},
             metrics=[(0, "train/loss", 2.0), (5, "train/loss", 1.0), (5, "val/ade", 0.9), (5, "epoch", 1.0)],
             results={"closed_loop": cl_a, "rollouts": rollouts})
    make_run(tmp_path, "rb", "eval", config={"lr": 3e-4, "model": {"dim": 64}, "same": "x"},
             parents={"datasets": ["demo@v1"], "runs": ["pre2"]},
             metrics=[(0, "train/loss", 1.5), (9, "train/loss", 1.2), (9, "val/ade", 0.7), (9, "epoch", 2.0)],
             legacy_metrics=True, results={"closed_loop": cl_b})
    return [find_run(r, tmp_path / "runs") for r in ("ra", "rb")]


def test_direction_and_best():
    assert direction("eval/safety/CR", DIRS) == "lower"
    assert direction("results/closed_loop/pdm/all/Safety@1", DIRS) == "higher"
    assert direction("val/ade", DIRS) == "lower"  # case-insensitive match on the last part
    assert direction("loss/policy", DIRS) == "lower" and direction("train/loss", {}) == "lower"
    assert direction("epoch", DIRS) is None
    assert best_of({"a": 1.0, "b": 2.0, "c": 1.0}, "lower") == ["a", "c"]
    assert best_of({"a": 1.0, "b": 1.0}, "lower") == []  # all equal: no best
    assert best_of({"a": 1.0, "b": None}, "higher") == []  # only one run has it
    assert best_of({"a": 1.0, "b": 2.0}, None) == []
    assert best_of({"a": 1.0190000000000001, "b": 1.019}, "higher") == []  # float noise is a tie
    assert best_of({"a": 0.5, "b": 0.5 + 1e-15, "c": 0.7}, "lower") == ["a", "b"]


def test_compare_diff_parents_and_metrics(two_runs):
    cmp = compare_runs(two_runs, DIRS)
    assert cmp.ids == ["ra", "rb"]
    assert cmp.config == {"lr": {"ra": 1e-3, "rb": 3e-4}, "only_a": {"ra": 1, "rb": None}}
    assert cmp.parents["runs"] == {"ra": ["pre1"], "rb": ["pre2"]}
    assert cmp.parents["datasets"] == {"ra": ["demo@v1"], "rb": ["demo@v1"]}
    m = {r.name: r for r in cmp.metrics}
    assert m["train/loss"].values == {"ra": 1.0, "rb": 1.2} and m["train/loss"].best == ["ra"]
    assert m["val/ade"].best == ["rb"] and m["epoch"].better is None and m["epoch"].best == []
    cr = m["results/closed_loop/pdm/all/CR"]
    assert cr.values == {"ra": 0.25, "rb": 0.0} and cr.better == "lower" and cr.best == ["rb"]
    assert m["results/closed_loop/pdm/all/Safety@1"].best == []  # equal
    assert m["results/closed_loop/gen/all/CR"].values == {"ra": 0.5, "rb": None}
    assert not any(n.startswith("results/rollouts") for n in m)  # a per-row table is not a summary


def test_compare_metric_filter(two_runs):
    cmp = compare_runs(two_runs, DIRS, metrics=["*/CR", "val/*"])
    assert [m.name for m in cmp.metrics] == ["results/closed_loop/gen/all/CR", "results/closed_loop/pdm/all/CR",
                                             "val/ade"]


def test_compare_formats(two_runs):
    cmp = compare_runs(two_runs, DIRS)
    md = to_markdown(cmp)
    assert "| train/loss ↓ | **1** | 1.2 |" in md and "| lr | 0.001 | 0.0003 |" in md
    rows = list(csv.reader(io.StringIO(to_csv(cmp))))
    assert rows[0] == ["section", "key", "ra", "rb", "better", "best"]
    assert ["metric", "results/closed_loop/pdm/all/CR", "0.25", "0.0", "lower", "rb"] in rows
    assert ["config", "only_a", "1", "", "", ""] in rows
    obj = json.loads(to_json(cmp))
    ade = next(r for r in obj["metrics"] if r["name"] == "val/ade")
    assert ade == {"name": "val/ade", "values": {"ra": 0.9, "rb": 0.7}, "better": "lower", "best": ["rb"]}


def test_compare_needs_two_distinct_runs(two_runs):
    with pytest.raises(Rad2InputError, match="at least two"):
        compare_runs(two_runs[:1])
    with pytest.raises(Rad2InputError, match="twice"):
        compare_runs([two_runs[0], two_runs[0]])
