"""``rad2 eval`` on several datasets: a row per dataset equal to evaluating it alone, and an
overall row equal (closed loop) to evaluating the merged dataset; --checkpoint."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.errors import Rad2InputError

runner = CliRunner()
CFG = dict(candidates=4, sample_steps=1, baselines=("constant_velocity",), record=0)


@pytest.fixture(scope="module")
def parts(tiny_chain):
    """Datasets evany-a, evany-b (two clips of tiny each) and their merge evany-ab, in the tiny chain."""
    import os

    from rad2cli.recipes.ingest import merge_datasets
    from rad2cli.data.store import open_dataset, write_dataset

    old = os.environ.get("RAD2_HOME")
    os.environ["RAD2_HOME"] = str(tiny_chain["home"])
    try:
        tiny = open_dataset("tiny")
        ids = tiny.clip_ids
        write_dataset("evany-a", tiny.clips(ids[:2]), source="test")
        write_dataset("evany-b", tiny.clips(ids[2:4]), source="test")
        merge_datasets(["evany-a", "evany-b"], "evany-ab")
    finally:
        os.environ.pop("RAD2_HOME") if old is None else os.environ.__setitem__("RAD2_HOME", old)
    return tiny_chain


def _rows(df: pd.DataFrame, label: str) -> pd.DataFrame:
    return df[df.dataset == label].drop(columns="dataset").reset_index(drop=True)


@pytest.mark.slow
def test_several_datasets_give_rows_per_dataset_and_overall(parts, monkeypatch):
    from rad2cli.recipes.evaluate import EvalConfig, evaluate
    from rad2cli.tracking.runs import find_run, read_metrics

    monkeypatch.setenv("RAD2_HOME", str(parts["home"]))
    pre = parts["pretrain"]
    res = runner.invoke(app, ["eval", pre, "--dataset", "evany-a", "--dataset", "evany-b", "-M", 4, "-K", 1,
                              "--baseline", "constant_velocity", "--record", 0])
    assert res.exit_code == 0, res.output
    assert "overall" in res.stdout and "evany-b" in res.stdout
    run = find_run(sorted(p.name for p in (parts["home"] / "runs").iterdir() if "-eval-" in p.name)[-1])
    ol = pd.read_parquet(f"{run['path']}/results/open_loop.parquet")
    cl = pd.read_parquet(f"{run['path']}/results/closed_loop.parquet")
    assert list(dict.fromkeys(cl.dataset)) == ["evany-a", "evany-b", "overall"]
    assert run["config"]["clips"] == 4 and len(run["parents"]["datasets"]) == 2
    assert json.loads((parts["home"] / "runs" / run["id"] / "clips.json").read_text()).keys() == {"evany-a", "evany-b"}
    for label in ("evany-a", "evany-b"):  # each dataset's rows are what evaluating it alone gives
        _, ol1, cl1 = evaluate(pre, label, cfg=EvalConfig(**CFG))
        assert list(ol1.dataset.unique()) == [label]
        pd.testing.assert_frame_equal(_rows(ol, label), _rows(ol1, label))
        pd.testing.assert_frame_equal(_rows(cl, label), _rows(cl1, label))
    # closed-loop environments draw from (seed, clip, rollout): pooled rows = the merged dataset's
    _, olm, clm = evaluate(pre, "evany-ab", cfg=EvalConfig(**CFG))
    pd.testing.assert_frame_equal(_rows(cl, "overall"), _rows(clm, "evany-ab"))
    assert list(_rows(ol, "overall").samples) == list(_rows(olm, "evany-ab").samples)
    names = set(read_metrics(run["path"]).name)
    assert {"closed_loop/generator/CR", "closed_loop/evany-a/generator/CR", "open_loop/evany-b/generator/ADE"} <= names


@pytest.mark.slow
def test_checkpoint_choice_and_bad_refs(parts, monkeypatch):
    from rad2cli.recipes.evaluate import EvalConfig, evaluate
    from rad2cli.engine.checkpoints import run_checkpoint
    from rad2cli.tracking.runs import find_run

    monkeypatch.setenv("RAD2_HOME", str(parts["home"]))
    info = find_run(parts["pretrain"])
    assert run_checkpoint(info, "last").name == "last.safetensors"
    assert run_checkpoint(info).name == run_checkpoint(info, "best").name == "best.safetensors"
    rid, _, _ = evaluate(parts["pretrain"], "evany-a", cfg=EvalConfig(**CFG), checkpoint="last")
    assert find_run(rid)["config"]["checkpoint"].endswith("last.safetensors")
    with pytest.raises(Rad2InputError, match="named twice"):
        evaluate(parts["pretrain"], ["evany-a", "evany-a"], cfg=EvalConfig(**CFG))
    before = sorted(p.name for p in (parts["home"] / "runs").iterdir())
    for args, needle in ((["--checkpoint", "newest"], "unknown checkpoint"), (["--dataset", "nope"], "unknown dataset")):
        res = runner.invoke(app, ["eval", parts["pretrain"], *args])
        assert res.exit_code == 2 and needle in res.stderr, res.output
    assert sorted(p.name for p in (parts["home"] / "runs").iterdir()) == before


def test_dataset_labels():
    from types import SimpleNamespace as NS

    from rad2cli.recipes.evaluate import dataset_labels

    a1, a2 = NS(name="a", subset=None, ref="a@v1"), NS(name="a", subset=None, ref="a@v2")
    b = NS(name="b", subset="safety/eval", ref="b@v3:safety/eval")
    assert dataset_labels([a1, b]) == ["a", "b:safety/eval"]
    assert dataset_labels([a1, a2, b]) == ["a@v1", "a@v2", "b:safety/eval"]  # a shared name: the full refs


def test_an_eval_run_saves_its_config_and_re_runs_from_it(parts, monkeypatch):
    """config.toml holds the resolved EvalConfig and the run's dataset, clips and seed;
    ``rad2 eval RUN --config`` gives the same tables; --set and named options win."""
    monkeypatch.setenv("RAD2_HOME", str(parts["home"]))

    def new_run(*args):
        before = set((parts["home"] / "runs").iterdir())
        res = runner.invoke(app, ["eval", parts["pretrain"], *args])
        assert res.exit_code == 0, res.output
        (path,) = [p for p in set((parts["home"] / "runs").iterdir()) - before if "-eval-" in p.name]
        return path

    first = new_run("--dataset", "evany-a", "-M", "4", "-K", "1", "--baseline", "constant_velocity", "--record", "0",
                    "--seed", "3")
    text = (first / "config.toml").read_text()
    assert "candidates = 4" in text and 'baselines = ["constant_velocity"]' in text and "seed = 3" in text
    second = new_run("--config", str(first / "config.toml"))
    pd.testing.assert_frame_equal(pd.read_parquet(first / "results" / "closed_loop.parquet"),
                                  pd.read_parquet(second / "results" / "closed_loop.parquet"))
    assert json.loads((second / "run.json").read_text())["seed"] == 3
    third = json.loads((new_run("--config", str(first / "config.toml"), "--set", "candidates=2", "--record", "1")
                        / "run.json").read_text())["config"]
    assert third["candidates"] == 2 and third["record"] == 1 and third["sample_steps"] == 1
    res = runner.invoke(app, ["eval", parts["pretrain"], "--set", "no_such=1"])
    assert res.exit_code == 2 and "no_such" in res.stderr
