"""``rad2 ablate --backend ray``: cells as Ray tasks give the same tables as the local loop,
failed cells are reported and reused cells skipped the same way, Ctrl-C marks the ablation
interrupted, and the backend options refuse bad input in one line.

Ray runs as a local instance (2 CPUs, a 200 MB object store), started once for the module;
the Ray tests skip, saying why, when Ray is missing or cannot start. Cells are the tiniest
real ones: eval cells (preset M, no training) of the session's tiny pretrain run on 2 clips.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace

import pandas as pd
import pytest
from typer.testing import CliRunner

from rad2cli import ablate as ab
from rad2cli.ablate import TABLE_METRICS

FIXED = ("--clips", "2", "--set", "baselines=", "--set", "record=0", "--set", "sample_steps=2")


def _rad2(*args):
    from rad2cli.cli.main import app

    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture
def home(tiny_chain, tmp_path, monkeypatch):
    """A private RAD2_HOME holding the tiny chain's datasets and pretrain run (no cells to reuse)."""
    h = tmp_path / "home"
    shutil.copytree(tiny_chain["home"] / "datasets", h / "datasets")
    shutil.copytree(tiny_chain["home"] / "runs" / tiny_chain["pretrain"], h / "runs" / tiny_chain["pretrain"])
    monkeypatch.setenv("RAD2_HOME", str(h))
    return h


def _ablations(home) -> list[str]:
    return sorted(p.name for p in (home / "runs").iterdir() if "-ablate-" in p.name)


def _info(home, run_id) -> dict:
    return json.loads((home / "runs" / run_id / "run.json").read_text())


def _tables(home, run_id):
    res = home / "runs" / run_id / "results"
    return pd.read_parquet(res / "ablation.parquet"), pd.read_parquet(res / "ablation_runs.parquet")


# ------------------------------------------------------------------ no Ray needed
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


def _toy_runner(job: ab.CellJob) -> str:
    """An eval-like child with a hand-made closed-loop table: CR = 1 / candidates + seed / 100."""
    from rad2cli.tracking.runs import start_run

    with start_run("eval", config={"run": job.base, "ablate": job.tag}, seed=job.seed,
                   parents={"runs": [job.ablation, job.base]}) as run:
        (run.path / "results").mkdir()
        cr = 1.0 / job.eval_cfg.candidates + job.seed / 100
        pd.DataFrame([{"planner": "generator", "clips": "all", **{m: 0.5 for m in TABLE_METRICS}, "CR": cr}]).to_parquet(
            run.path / "results" / "closed_loop.parquet")
        return run.id


class _DyingBackend:
    """A backend whose workers give up after ``survive`` results (Ray out of retries):
    ``map`` delivers those, then raises ``error``."""

    name = "ray"
    num_workers = 2

    def __init__(self, survive: int, error: BaseException):
        self.survive, self.error, self.items = survive, error, []

    def map(self, fn, items, *, on_result=None):
        self.items = list(items)
        for i, x in enumerate(self.items[:self.survive]):
            r = fn(x)
            if on_result is not None:
                on_result(i, r)
        raise self.error

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def test_cells_lost_with_their_workers_are_reported_failed_and_rerun_on_resume(rad2_home, base_run, monkeypatch):
    import rad2cli.backends as backends

    monkeypatch.setitem(ab.RUNNERS, "eval", _toy_runner)
    dying = _DyingBackend(1, RuntimeError("the actor died unexpectedly"))
    monkeypatch.setattr(backends, "make_backend", lambda *a, **k: dying)
    cfg = ab.AblateConfig(base=base_run, grid=(("candidates", ("2", "4", "8")),))
    aid, summary, results = ab.ablate(cfg, backend="ray")
    # the items are plain cell descriptions (no model, no config object), a few hundred bytes each
    assert [t.assignments for t in dying.items] == [("candidates=2",), ("candidates=4",), ("candidates=8",)]
    assert all(isinstance(t, ab.CellTask) and len(pickle.dumps(t)) < 2000 for t in dying.items)
    assert {t.home for t in dying.items} == {str(rad2_home.resolve())}
    assert list(results["status"]) == ["finished", "failed", "failed"]
    assert set(results["error"][1:]) == {"RuntimeError: the actor died unexpectedly"}
    assert summary["CR"].tolist()[0] == pytest.approx(0.5) and summary["failed"].tolist() == [0, 1, 1]
    from rad2cli.tracking.runs import find_run

    assert find_run(aid)["status"] == "finished" and find_run(aid)["config"]["backend"] == "ray"
    # resume (local): only the two lost cells run
    monkeypatch.setattr(backends, "make_backend", lambda *a, **k: backends.LocalBackend())
    _, summary2, results2 = ab.ablate(ab.resume_config(aid), resume=aid)
    assert results2["reused"].tolist() == [True, False, False]
    assert summary2["CR"].tolist() == pytest.approx([0.5, 0.25, 0.125])


def test_ctrl_c_in_the_ray_driver_marks_the_ablation_interrupted(rad2_home, base_run, monkeypatch):
    import rad2cli.backends as backends
    from rad2cli.tracking.runs import list_runs

    monkeypatch.setitem(ab.RUNNERS, "eval", _toy_runner)
    monkeypatch.setattr(backends, "make_backend", lambda *a, **k: _DyingBackend(1, KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        ab.ablate(ab.AblateConfig(base=base_run, grid=(("candidates", ("2", "4")),)), backend="ray")
    (aborted,) = list_runs(command="ablate")
    assert aborted["status"] == "interrupted"


def test_a_task_writes_into_the_home_it_names(tmp_path, base_run, rad2_home, monkeypatch):
    """A worker started in another folder (no RAD2_HOME) writes the child where the driver reads."""
    from rad2cli.tracking.runs import find_run

    monkeypatch.setitem(ab.RUNNERS, "eval", _toy_runner)
    task = ab.CellTask(runner="eval", ablation="a", base=base_run, assignments=("candidates=4",), seed=1, dataset=None,
                       clips=None, budget=None, eval_set=("record=0",), tag={"key": "k", "cell": "candidates=4", "seed": 1},
                       clips_group="all", planner=None, home=str(rad2_home.resolve()))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.delenv("RAD2_HOME")
    monkeypatch.chdir(elsewhere)
    row = ab.run_cell_task(task)
    assert row["status"] == "finished" and row["CR"] == pytest.approx(0.26) and not row["reused"]
    assert (rad2_home / "runs" / row["run"] / "run.json").is_file() and not (elsewhere / "runs").exists()
    monkeypatch.setenv("RAD2_HOME", str(rad2_home))
    assert find_run(row["run"])["config"]["ablate"]["key"] == "k"
    # a task no runner can take is a failed row, not an exception
    bad = ab.run_cell_task(replace(task, runner="nope"))
    assert bad["status"] == "failed" and "no nope cell runner" in bad["error"]


# ------------------------------------------------------------------ on a local Ray instance
def test_same_table_on_local_and_ray(ray_session, home, tiny_chain):
    pre = tiny_chain["pretrain"]
    res = _rad2("ablate", "--base", pre, "--preset", "M", *FIXED)
    assert res.exit_code == 0, res.output
    (local,) = _ablations(home)
    res = _rad2("ablate", "--base", pre, "--preset", "M", *FIXED, "--backend", "ray", "--workers", 2, "--fresh")
    assert res.exit_code == 0 and "0 reused" in res.stdout, res.output
    (remote,) = set(_ablations(home)) - {local}
    (s_loc, r_loc), (s_ray, r_ray) = _tables(home, local), _tables(home, remote)
    assert s_ray["candidates"].tolist() == ["8", "16", "32", "64", "128"] and s_ray["failed"].tolist() == [0] * 5
    pd.testing.assert_frame_equal(s_loc.drop(columns="runs"), s_ray.drop(columns="runs"))
    pd.testing.assert_frame_equal(r_loc.drop(columns="run"), r_ray.drop(columns="run"))
    assert _info(home, remote)["config"]["backend"] == "ray" and _info(home, remote)["config"]["workers"] == 2
    # the ray cells are ordinary eval runs in the same runs folder, written by the worker processes
    pids = set()
    for a, b in zip(r_loc["run"], r_ray["run"]):
        info = _info(home, b)
        assert info["status"] == "finished" and info["parents"]["runs"] == [remote, pre]
        assert info["config"]["ablate"]["ablation"] == remote
        pids.add(info["pid"])
        pd.testing.assert_frame_equal(pd.read_parquet(home / "runs" / a / "results" / "closed_loop.parquet"),
                                      pd.read_parquet(home / "runs" / b / "results" / "closed_loop.parquet"))
    assert os.getpid() not in pids and 1 <= len(pids) <= 2


def test_failed_cell_on_ray_is_reported_and_reuse_after_a_crash(ray_session, home, tiny_chain):
    pre = tiny_chain["pretrain"]
    grid = ("--grid", "candidates=2,4,2000")  # M = 2000 is over the generator's limit: that cell fails
    res = _rad2("ablate", "--base", pre, *grid, *FIXED, "--backend", "ray", "--workers", 2)
    assert res.exit_code == 1, res.output
    (aid,) = _ablations(home)
    assert f"1 cell run(s) failed; rerun with: rad2 ablate --resume {aid}" in res.stderr
    s, r = _tables(home, aid)
    assert r["status"].tolist() == ["finished", "finished", "failed"] and s["seeds"].tolist() == [1, 1, 0]
    assert r["error"][2] == "Rad2InputError: num_candidates=2000 must be in 1..1024 (field num_candidates)"
    assert "1 failed: Rad2InputError: num_candidates=2000" in (home / "runs" / aid / "results" / "ablation.md").read_text()
    # a crash killed the candidates=4 child (staged, status running, dead pid): resuming on Ray reruns it
    # and the failed cell, reuses candidates=2, and gives the same table
    child = home / "runs" / r["run"][1]
    info = json.loads((child / "run.json").read_text())
    info.update(status="running", pid=2 ** 22 + 12345)  # no such process
    staged = home / "runs" / ".staging" / child.name
    staged.parent.mkdir(exist_ok=True)
    child.rename(staged)
    (staged / "run.json").write_text(json.dumps(info))
    evals = len(list((home / "runs").glob("*-eval-*")))
    res = _rad2("ablate", "--resume", aid, "--backend", "ray", "--workers", 2)
    assert res.exit_code == 1 and "1 reused" in res.stdout, res.output
    (resumed,) = set(_ablations(home)) - {aid}
    assert _info(home, resumed)["parents"]["runs"] == [pre, aid]
    s2, r2 = _tables(home, resumed)
    assert r2["reused"].tolist() == [True, False, False] and r2["run"][0] == r["run"][0]
    assert len(list((home / "runs").glob("*-eval-*"))) == evals + 1  # candidates=4 again; M = 2000 fails before a run
    pd.testing.assert_frame_equal(s.drop(columns="runs"), s2.drop(columns="runs"))
    # the local loop reports the same failure and the same numbers
    res = _rad2("ablate", "--base", pre, *grid, *FIXED, "--fresh")
    assert res.exit_code == 1, res.output
    (loc,) = set(_ablations(home)) - {aid, resumed}
    s_loc, r_loc = _tables(home, loc)
    pd.testing.assert_frame_equal(s.drop(columns="runs"), s_loc.drop(columns="runs"))
    pd.testing.assert_frame_equal(r.drop(columns="run"), r_loc.drop(columns="run"))


def test_ctrl_c_during_ray_cells_leaves_the_ablation_interrupted(ray_session, home, tiny_chain):
    """SIGINT to ``rad2 ablate --backend ray`` while a worker runs a cell: the ablation reads
    interrupted and the half-done child killed, not left "running"."""
    address = ray_session.get_runtime_context().gcs_address  # join this module's instance
    cmd = [sys.executable, "-m", "rad2cli.cli.main", "ablate", "--base", tiny_chain["pretrain"], "--preset", "M",
           "--seeds", 2, *FIXED[2:], "--clips", 24, "--backend", "ray", "--ray-address", address, "--workers", 1]
    p = subprocess.Popen([str(c) for c in cmd], env={**os.environ, "RAD2_HOME": str(home)}, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # even when pytest ignores it
    staging = home / "runs" / ".staging"
    try:
        deadline = time.time() + 300  # a loaded 2-core machine can take minutes to start a Ray worker
        while time.time() < deadline and p.poll() is None and not list(staging.glob("*-eval-*")):
            time.sleep(0.1)
        if not list(staging.glob("*-eval-*")):
            p.kill()
            raise AssertionError(f"no cell started (exit {p.poll()}): {p.communicate()[1][-2000:]}")
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    from rad2cli.tracking.runs import list_runs

    (abl,) = list_runs(command="ablate")
    assert abl["status"] == "interrupted"
    kids = [i for i in list_runs(command="eval") if abl["id"] in i["parents"]["runs"]]
    assert kids and all(k["status"] in ("finished", "killed", "interrupted") for k in kids)
    assert any(k["status"] != "finished" for k in kids)  # the cell that was running is not left "running"
