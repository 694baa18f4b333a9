"""``rad2 runs`` commands on hand-made run folders (RAD2_HOME in a tmp dir)."""

from __future__ import annotations

import csv
import io
import json

import pandas as pd
import pytest
from fake_runs import chain, make_run
from cli_run import err_line, rad2

from rad2cli.tracking.runs import start_run


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("RAD2_HOME", str(tmp_path))
    r = chain(tmp_path)
    cl = {"eval": pd.DataFrame({"planner": ["gen"], "clips": ["all"], "CR": [0.25], "Safety@1": [0.5]}),
          "bad_eval": pd.DataFrame({"planner": ["gen"], "clips": ["all"], "CR": [0.5], "Safety@1": [0.75]})}
    for role, df in cl.items():
        d = tmp_path / "runs" / r[role]
        (d / "results").mkdir()
        df.to_parquet(d / "results" / "closed_loop.parquet", index=False)
    make_run(tmp_path, "m1", "rl", config={"lr": 0.1}, metrics=[(s, "train/loss", 4.0 - s) for s in range(4)])
    make_run(tmp_path, "m2", "rl", config={"lr": 0.2}, metrics=[(s, "train/loss", 5.0 - s) for s in range(4)])
    return tmp_path, r


def test_compare(home):
    h, r = home
    res = rad2("runs", "compare", r["eval"], r["bad_eval"], "--format", "md")
    assert res.exit_code == 0, res.output
    assert "| results/closed_loop/gen/all/CR ↓ | **0.25** | 0.5 |" in res.stdout
    assert "| results/closed_loop/gen/all/Safety@1 ↑ | 0.5 | **0.75** |" in res.stdout
    assert f"| runs | {r['rl']} | {r['bad_pre']} |" in res.stdout
    res = rad2("runs", "compare", "m1", "m2", "--format", "csv")
    rows = list(csv.reader(io.StringIO(res.stdout)))
    assert ["config", "lr", "0.1", "0.2", "", ""] in rows and ["metric", "train/loss", "1.0", "2.0", "lower", "m1"] in rows
    res = rad2("runs", "compare", "m1", "m2")
    assert res.exit_code == 0 and "★" in res.stdout and "train/loss" in res.stdout
    obj = json.loads(rad2("runs", "compare", "m1", "m2", "--format", "json").stdout)
    assert obj["config"] == {"lr": {"m1": 0.1, "m2": 0.2}}


def test_query(home):
    h, r = home
    res = rad2("runs", "query", "select run_id, value from metrics where name = 'train/loss' "
               "order by value, run_id limit 3", "--format", "csv")
    assert res.exit_code == 0, res.output
    assert res.stdout.splitlines() == ["run_id,value", "m1,1.0", "m1,2.0", "m2,2.0"]
    res = rad2("runs", "query", "select run_id, CR from results order by CR", "--format", "json")
    assert [(x["run_id"], x["CR"]) for x in json.loads(res.stdout)] == [(r["eval"], 0.25), (r["bad_eval"], 0.5)]
    res = rad2("runs", "query", "select status, count(*) as n from runs group by status order by status")
    assert res.exit_code == 0 and "interrupted" in res.stdout and "3 row(s)" in res.stdout
    res = rad2("runs", "query", "select * from nowhere")
    assert res.exit_code == 2 and "nowhere" in err_line(res)


def test_lineage(home):
    h, r = home
    res = rad2("runs", "lineage", r["rl"])
    assert res.exit_code == 0, res.output
    anc, desc = res.stdout.split("descendants")
    assert r["ingest"] in anc and "demo@v1aaaaaaaaaa" in anc and r["eval"] in desc
    res = rad2("runs", "lineage", "demo", "--format", "dot")
    assert res.exit_code == 0 and res.stdout.startswith("digraph") and r["lone"] in res.stdout
    res = rad2("runs", "lineage", "nothing-here")
    assert res.exit_code == 2 and "unknown run or dataset" in err_line(res)


def test_gc_dry_run_then_yes(home):
    h, r = home
    res = rad2("runs", "gc")
    assert res.exit_code == 0, res.output
    assert "would delete" in res.stdout and r["lone"] in res.stdout and "would free" in res.stdout
    assert f"named by run {r['bad_eval']}" in res.stdout
    assert (h / "runs" / r["lone"]).is_dir()
    res = rad2("runs", "gc", "--yes")
    assert res.exit_code == 0 and "freed" in res.stdout
    assert not (h / "runs" / r["lone"]).exists() and (h / "runs" / r["bad_pre"]).is_dir()
    res = rad2("runs", "gc", "--yes")
    assert "nothing to delete" in res.stdout
    for args, needle in [(["--status", "running"], "never deletes running"), (["--older-than", "soon"], "invalid age")]:
        res = rad2("runs", "gc", *args)
        assert res.exit_code == 2 and needle in err_line(res)


def test_tag_and_ls_filter(home):
    h, r = home
    res = rad2("runs", "tag", "m1", "stage=rl", "keep=yes", "--note", "first try")
    assert res.exit_code == 0, res.output
    assert "keep=yes stage=rl" in res.stdout and "1 note(s)" in res.stdout
    res = rad2("runs", "ls", "--tag", "stage=rl")
    assert res.exit_code == 0 and "m1" in res.stdout and "m2" not in res.stdout
    res = rad2("runs", "show", "m1")
    assert "tags: keep=yes stage=rl" in res.stdout and "first try" in res.stdout
    for args, needle in [(["m1"], "nothing to do"), (["m1", "novalue"], "needs a value"), (["m1", "a b=1"], "invalid tag")]:
        res = rad2("runs", "tag", *args)
        assert res.exit_code == 2 and needle in err_line(res)


def test_plot(home, tmp_path):
    h, r = home
    res = rad2("runs", "plot", "m1", "m2", "--metric", "train/loss")
    assert res.exit_code == 0, res.output
    assert "█▆▃▁" in res.stdout and "0–3" in res.stdout
    out = tmp_path / "loss.png"
    res = rad2("runs", "plot", "m1", "m2", "--metric", "train/loss", "--out", out)
    assert res.exit_code == 0 and out.read_bytes()[:4] == b"\x89PNG"
    res = rad2("runs", "plot", "m1", "--metric", "nope")
    assert res.exit_code == 2 and "no run has metric" in err_line(res)


def test_show_reads_metrics_of_a_live_run(home):
    h, r = home
    with start_run("rl", root=h / "runs") as run:
        run.log_metrics(7, {"train/loss": 0.5})
        run.flush_metrics()
        res = rad2("runs", "show", run.id)
        assert res.exit_code == 0, res.output
        assert "status: running" in res.stdout and "train/loss=0.5 @ 7" in res.stdout


@pytest.mark.parametrize("args", [["compare", "m1"], ["compare", "m1", "nope"], ["query", "x", "--format", "xml"],
                                  ["lineage", "m1", "--format", "svg"]])
def test_bad_input_is_one_line(home, args):
    res = rad2("runs", *args)
    assert res.exit_code == 2, res.output
    err_line(res)
