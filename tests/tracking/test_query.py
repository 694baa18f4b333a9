"""query: the runs, metrics and results views; bad SQL is one user error."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from fake_runs import make_run
from rad2cli.errors import Rad2InputError
from rad2cli.tracking.query import format_frame, run_query, runs_table
from rad2cli.tracking.tags import write_tags


@pytest.fixture
def root(tmp_path):
    make_run(tmp_path, "r1", "rl", config={"lr": 1e-3, "group_size": 4, "model": {"dim": 64}, "flags": ["a"]},
             parents={"datasets": ["cur@v2"], "runs": ["pre"]},
             metrics=[(0, "eval/safety/CR", 0.5), (10, "eval/safety/CR", 0.25), (10, "loss", 1.0)],
             results={"closed_loop": pd.DataFrame({"planner": ["gen"], "CR": [0.25]})})
    make_run(tmp_path, "r2", "rl", status="failed", config={"lr": 3e-4, "group_size": "4"},
             metrics=[(0, "eval/safety/CR", 0.125)], legacy_metrics=True,
             results={"closed_loop": pd.DataFrame({"planner": ["gen"], "CR": [0.5]}),
                      "open_loop": pd.DataFrame({"planner": ["gen"], "ADE": [1.5], "run_id": ["child"]})})
    make_run(tmp_path, "r3", "ingest synthetic")
    write_tags(tmp_path / "runs" / "r1", {"best": "yes"}, note="the keeper")
    return tmp_path / "runs"


def test_runs_view(root):
    df = run_query("select * from runs order by run_id", root)
    assert list(df.run_id) == ["r1", "r2", "r3"] and list(df.status) == ["finished", "failed", "finished"]
    assert df.config_lr.tolist()[:2] == [1e-3, 3e-4] and df.config_model_dim.tolist()[0] == 64
    assert df.config_group_size.tolist()[:2] == ["4", "4"]  # int in one run, text in another: text
    assert df.config_flags.tolist()[0] == '["a"]'
    assert list(df.parent_runs[0]) == ["pre"] and list(df.parent_datasets[0]) == ["cur@v2"]
    assert df.tag_best.tolist()[0] == "yes" and df.note.tolist()[0] == "the keeper"
    types = dict(run_query("select column_name, column_type from (describe runs)", root).values)
    assert types["config_lr"] == "DOUBLE" and types["config_model_dim"] == "BIGINT" and types["start"] == "TIMESTAMP"
    one = run_query("select run_id from runs where list_contains(parent_runs, 'pre')", root)
    assert one.run_id.tolist() == ["r1"]


def test_metrics_view_all_runs_and_layouts(root):
    df = run_query("select run_id, value from metrics where name = 'eval/safety/CR' order by value limit 5", root)
    assert list(zip(df.run_id, df.value)) == [("r2", 0.125), ("r1", 0.25), ("r1", 0.5)]
    n = run_query("select run_id, count(*) as n from metrics group by run_id order by run_id", root)
    assert list(zip(n.run_id, n.n)) == [("r1", 3), ("r2", 1)]


def test_results_view_union_by_name(root):
    df = run_query("select run_id, table_name, planner, CR, ADE, row_run_id from results "
                   "order by run_id, table_name", root)
    assert list(zip(df.run_id, df.table_name)) == [("r1", "closed_loop"), ("r2", "closed_loop"), ("r2", "open_loop")]
    assert df.CR.tolist()[:2] == [0.25, 0.5] and pd.isna(df.CR.tolist()[2])
    assert df.ADE.tolist()[2] == 1.5 and df.row_run_id.tolist()[2] == "child"


def test_empty_home_has_the_views(tmp_path):
    assert run_query("select count(*) as n from metrics", tmp_path / "runs").n.tolist() == [0]
    assert run_query("select count(*) as n from results", tmp_path / "runs").n.tolist() == [0]
    assert run_query("select count(*) as n from runs", tmp_path / "runs").n.tolist() == [0]


@pytest.mark.parametrize("sql,needle", [
    ("selec 1", "syntax error"),
    ("select nope from runs", "nope"),
    ("select * from no_such_view", "no_such_view"),
    ("   ", "empty query"),
])
def test_bad_query_is_one_line(root, sql, needle):
    with pytest.raises(Rad2InputError, match=needle) as e:
        run_query(sql, root)
    assert "\n" not in str(e.value)


def test_formats(root):
    df = run_query("select run_id, start, config_lr from runs where run_id = 'r1'", root)
    assert format_frame(df, "csv").splitlines() == ["run_id,start,config_lr", "r1,2026-01-01T00:00:00Z,0.001"]
    (rec,) = json.loads(format_frame(df, "json"))
    assert rec["run_id"] == "r1" and rec["start"].startswith("2026-01-01T00:00:00") and rec["config_lr"] == 0.001


def test_runs_table_with_no_runs():
    t = runs_table([])
    assert t.num_rows == 0 and "run_id" in t.column_names
