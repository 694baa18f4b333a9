"""``rad2cli/tracking/results.py``: a run's final values — the last value of each metric and
the cells of its summary result tables (per-clip tables left out); a corrupt table is one line."""

from __future__ import annotations

import pandas as pd
import pytest

from fake_runs import make_run
from rad2cli.errors import Rad2InputError
from rad2cli.tracking.results import (MAX_SUMMARY_ROWS, final_values, last_metrics, read_result, result_tables,
                                      table_values)


def test_result_tables_as_values():
    df = pd.DataFrame({"planner": ["pdm", "gen"], "clips": ["all", "safety"], "CR": [0.25, 0.5]})
    assert table_values(df, "closed_loop") == {"results/closed_loop/pdm/all/CR": 0.25,
                                               "results/closed_loop/gen/safety/CR": 0.5}
    assert table_values(pd.DataFrame({"planner": ["a", "a"], "CR": [0.1, 0.2]}), "t") == {}  # keys not unique
    assert table_values(pd.DataFrame({"CR": [0.1]}), "t") == {"results/t/CR": 0.1}
    assert table_values(pd.DataFrame({"clip_id": ["c0"], "reward": [1.0]}), "rollouts") == {}  # per clip


def test_last_value_is_highest_step(tmp_path):
    d = make_run(tmp_path, "r", metrics=[(5, "a", 1.0), (2, "a", 9.0), (5, "a", 2.0)])
    assert final_values(d) == {"a": 2.0}


def test_tables_over_the_row_limit_bools_and_nans():
    df = pd.DataFrame({"k": [f"r{i}" for i in range(MAX_SUMMARY_ROWS + 1)], "v": 1.0})
    assert MAX_SUMMARY_ROWS == 64 and table_values(df, "t") == {}
    assert len(table_values(df.iloc[:MAX_SUMMARY_ROWS], "t")) == MAX_SUMMARY_ROWS
    assert table_values(pd.DataFrame({"CR": [0.1, 0.2]}), "t") == {}  # no keys and two rows: which is which?
    assert table_values(pd.DataFrame(), "t") == {}
    mixed = pd.DataFrame({"planner": ["a", "b"], "ok": [True, False], "n": [3, 4], "CR": [0.5, float("nan")]})
    # a bool column is a key, not a value; a NaN cell is left out; ints become floats
    assert table_values(mixed, "t") == {"results/t/a/True/n": 3.0, "results/t/a/True/CR": 0.5,
                                        "results/t/b/False/n": 4.0}


def test_final_values_join_metrics_and_summary_tables_and_skip_per_clip_ones(tmp_path):
    cl = pd.DataFrame({"planner": ["pdm"], "clips": ["all"], "CR": [0.25]})
    per_clip = pd.DataFrame({"clip_id": ["c0", "c1"], "reward": [1.0, 2.0]})
    d = make_run(tmp_path, "r", metrics=[(0, "loss", 3.0), (1, "loss", 1.5), (1, "ade", 0.7)],
                 results={"closed_loop": cl, "rollouts": per_clip})
    assert list(result_tables(d)) == ["closed_loop", "rollouts"]
    assert last_metrics(d) == {"ade": 0.7, "loss": 1.5}
    assert final_values(d) == {"ade": 0.7, "loss": 1.5, "results/closed_loop/pdm/all/CR": 0.25}


def test_a_run_without_metrics_or_results_has_no_values(tmp_path):
    d = make_run(tmp_path, "empty")
    assert result_tables(d) == {} and last_metrics(d) == {} and final_values(d) == {}


def test_a_corrupt_result_table_is_one_line_naming_the_file(tmp_path):
    d = make_run(tmp_path, "r", results={"closed_loop": pd.DataFrame({"CR": [0.1]})})
    p = d / "results" / "closed_loop.parquet"
    p.write_bytes(p.read_bytes()[:40])
    with pytest.raises(Rad2InputError, match="corrupt result table") as e:
        read_result(p)
    assert e.value.file == str(p) and "\n" not in str(e.value)
    with pytest.raises(Rad2InputError):
        final_values(d)
