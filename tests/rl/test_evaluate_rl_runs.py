"""The must-show of issue 33: ``rad2 eval RL_RUN --dataset real`` runs a trained RAD-2 policy
(G + D, argmax) on a merged set of every real sample in ../shared/data, a dataset nobody
curated; and on its own curated dataset an rl run is still evaluated on the eval subsets."""

from __future__ import annotations

import pandas as pd
import pytest
from cli_run import rad2


TINY = ["--group-size", 2, "-M", 4, "-K", 1, "--clips-per-batch", 2, "--val-clips", 1, "--eval-every", 2,
        "--disc-steps", 1, "--no-baselines", "--filter-std", 0, "--scorer-steps", 3, "--scorer-clips", 2]
EVAL = ["-M", 4, "-K", 1, "--baseline", "constant_velocity", "--record", 1]


def _last(home, kind: str) -> str:
    return sorted(p.name for p in (home / "runs").iterdir() if kind in p.name)[-1]


@pytest.mark.slow
def test_eval_rl_run_on_every_real_sample(curated, shared_data, monkeypatch):
    from rad2cli.data.store import open_dataset
    from rad2cli.tracking.runs import find_run

    home = curated["home"]
    monkeypatch.setenv("RAD2_HOME", str(home))
    res = rad2("rl", "--dataset", curated["curated"], "--generator", curated["pretrain"], *TINY, "--batches", 2)
    assert res.exit_code == 0, res.output
    rl = _last(home, "-rl-")
    res = rad2("ingest", "auto", shared_data, "--name", "real")
    assert res.exit_code == 0, res.output
    real = open_dataset("real")
    assert not real.subsets and set(real.clips_table.source) == {"av2", "av2-sensor", "womd", "scenarionet"}

    res = rad2("eval", rl, "--dataset", "real", *EVAL)
    assert res.exit_code == 0, res.output  # before: "dataset real@… has no subset 'eval'"
    assert "rad2" in res.stdout and "IL (random candidate)" in res.stdout
    ev = find_run(_last(home, "-eval-"))
    assert ev["parents"] == {"datasets": [real.version_ref], "runs": [rl]}
    assert ev["config"]["checkpoint"].endswith("generator_best.safetensors")  # best where saved
    cl = pd.read_parquet(f"{ev['path']}/results/closed_loop.parquet")
    rows = cl[(cl.planner == "rad2") & (cl.clips == "all")]
    assert list(rows.dataset) == ["real"] and int(rows.n.iloc[0]) == len(real)
    roll = pd.read_parquet(f"{ev['path']}/results/rollouts.parquet")
    assert set(roll[roll.planner == "rad2"].clip_id) == set(real.clip_ids)
    from rad2cli.tracking.headline import headline

    assert headline(ev).startswith("CR ")  # what runs ls shows for it


@pytest.mark.slow
def test_rl_run_on_its_curated_dataset_uses_the_eval_subsets(curated, monkeypatch):
    from rad2cli.data.store import open_dataset
    from rad2cli.tracking.runs import find_run

    home = curated["home"]
    monkeypatch.setenv("RAD2_HOME", str(home))
    res = rad2("rl", "--dataset", curated["curated"], "--generator", curated["pretrain"], *TINY, "--batches", 1)
    assert res.exit_code == 0, res.output
    rl = _last(home, "-rl-")
    res = rad2("eval", rl, "--checkpoint", "last", *EVAL)
    assert res.exit_code == 0, res.output
    ev = find_run(_last(home, "-eval-"))
    assert ev["config"]["checkpoint"].endswith("generator_last.safetensors")
    ds = open_dataset(f"{curated['curated']}:eval")
    assert ev["config"]["dataset"] == ds.ref and ev["config"]["clips"] == len(ds)
