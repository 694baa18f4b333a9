"""The CLI end to end on tiny budgets, and its handling of bad input (one line, exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from cli_run import err_line, rad2

from rad2cli.tracking.runs import read_metrics


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    import os

    h = tmp_path_factory.mktemp("home")
    old = os.environ.get("RAD2_HOME")
    os.environ["RAD2_HOME"] = str(h)
    yield h
    if old is None:
        os.environ.pop("RAD2_HOME")
    else:
        os.environ["RAD2_HOME"] = old


@pytest.fixture(scope="module")
def dataset(home):
    res = rad2("ingest", "synthetic", "--clips", 10, "--seed", 3, "--name", "tiny", "--workers", 1)
    assert res.exit_code == 0, res.output
    return "tiny"


def test_ingest_makes_dataset_and_run(home, dataset):
    res = rad2("datasets", "ls")
    assert res.exit_code == 0 and "tiny" in res.stdout
    res = rad2("datasets", "show", dataset, "--clips")
    assert res.exit_code == 0 and "syn-3-00009" in res.stdout and "lead_brake" in res.stdout
    (v,) = list((home / "datasets" / "tiny").iterdir())
    m = json.loads((v / "manifest.json").read_text())
    res = rad2("runs", "ls", "--command", "ingest synthetic")
    assert res.exit_code == 0 and "ingest synthetic" in res.stdout
    assert m["run_id"] and (home / "runs" / m["run_id"] / "run.json").is_file()
    info = json.loads((home / "runs" / m["run_id"] / "run.json").read_text())
    assert info["status"] == "finished" and info["outputs"]["datasets"] == [f"tiny@{v.name}"]
    res = rad2("runs", "show", m["run_id"])
    assert res.exit_code == 0 and "finished" in res.stdout


def test_sim_pretrain_eval_view(home, dataset):
    res = rad2("sim", "run", "--dataset", dataset, "--planner", "log_replay", "--planner", "pdm", "--clips", 3, "--record", 1)
    assert res.exit_code == 0, res.output
    assert "log_replay" in res.stdout and "Safety@1" in res.stdout
    sim = sorted((home / "runs").glob("*-sim-run-*"))[-1]
    assert (sim / "results" / "closed_loop.md").is_file() and (sim / "recording.rrd").is_file()
    res = rad2("pretrain", "--dataset", dataset, "--epochs", 1, "--max-steps", 3, "--batch-size", 8, "--val-clips", 2)
    assert res.exit_code == 0, res.output
    pre = sorted((home / "runs").glob("*-pretrain-*"))[-1]
    assert (pre / "checkpoints" / "best.safetensors").is_file() and (pre / "checkpoints" / "last.safetensors").is_file()
    m = read_metrics(pre)
    assert {"train/loss", "val/ade", "val/fde"} <= set(m["name"])
    assert json.loads((pre / "run.json").read_text())["status"] == "finished"
    from rad2cli.viz.inspect import is_truncated, summary

    rec = summary(pre / "recording.rrd")
    assert "train/loss" in rec["entities"] and rec["entities"]["train/loss"]["rows"] == 3
    assert "train_step" in rec["timelines"] and not is_truncated(pre / "recording.rrd")
    res = rad2("pretrain", "--resume", pre.name, "--epochs", 2, "--max-steps", 6)
    assert res.exit_code == 0, res.output
    resumed = sorted((home / "runs").glob("*-pretrain-*"))[-1]
    info = json.loads((resumed / "run.json").read_text())
    assert info["parents"]["runs"] == [pre.name]
    steps = read_metrics(resumed)["step"]
    assert steps.min() > 3  # continued from the checkpoint's step
    res = rad2("eval", pre.name, "--clips", 2, "-M", 4, "-K", 2, "--baseline", "constant_velocity", "--record", 1)
    assert res.exit_code == 0, res.output
    assert "generator best-of-4" in res.stdout and "constant_velocity" in res.stdout
    ev = sorted((home / "runs").glob("*-eval-*"))[-1]
    for t in ("open_loop", "closed_loop"):
        assert (ev / "results" / f"{t}.parquet").is_file() and (ev / "results" / f"{t}.md").is_file()
    assert (ev / "recording.rrd").is_file()


@pytest.mark.parametrize("args,needle", [
    (["datasets", "show", "nope"], "unknown dataset"),
    (["datasets", "show", "../etc"], "invalid dataset name"),
    (["ingest", "synthetic", "--clips", 2, "--name", "a/b"], "invalid dataset name"),
    (["ingest", "av2", "/no/such/place", "--name", "x"], "no such file"),
    (["runs", "show", "nope"], "unknown run"),
    (["runs", "ls", "--status", "bogus"], "unknown status"),
    (["sim", "run", "--dataset", "tiny", "--planner", "teleport"], "unknown planner"),
    (["sim", "run", "--dataset", "tiny", "--h-reuse", 0], "h-reuse"),
    (["pretrain"], "--dataset"),
    (["view", "tiny"], "--clip"),
])
def test_bad_input_one_line_exit_2(home, dataset, args, needle):
    before = sorted(p.name for p in (home / "runs").iterdir())
    res = rad2(*args)
    assert res.exit_code == 2, res.output
    assert needle in err_line(res)
    assert sorted(p.name for p in (home / "runs").iterdir()) == before  # no run left behind


def test_bad_checkpoint_and_sampling_args(home, dataset):
    pre = sorted((home / "runs").glob("*-pretrain-*"))
    if not pre:
        pytest.skip("needs the pretrain run of test_sim_pretrain_eval_view")
    res = rad2("eval", pre[0].name, "-M", 0)
    assert res.exit_code == 2 and "num_candidates" in err_line(res)
    res = rad2("eval", pre[0].name, "-K", 1000)
    assert res.exit_code == 2 and "num_steps" in err_line(res)
    ck = pre[0] / "checkpoints" / "best.safetensors"
    data = ck.read_bytes()
    ck.write_bytes(data[: len(data) // 3])
    try:
        res = rad2("eval", pre[0].name, "--clips", 1)
        assert res.exit_code == 2 and "best.safetensors" in err_line(res)
    finally:
        ck.write_bytes(data)


def test_corrupt_dataset_is_refused(home, dataset):
    (v,) = list((home / "datasets" / "tiny").iterdir())
    p = v / "map.parquet"
    data = p.read_bytes()
    p.write_bytes(data[:100])
    try:
        res = rad2("sim", "run", "--dataset", "tiny", "--clips", 1)
        assert res.exit_code == 2 and "map.parquet" in err_line(res)
    finally:
        p.write_bytes(data)


def test_view_screenshot_of_dataset_clip(home, dataset, tmp_path):
    out = tmp_path / "clip.png"
    res = rad2("view", dataset, "--clip", "syn-3-00000", "--screenshot", out)
    if res.exit_code == 2:
        assert "mesa-vulkan-drivers" in err_line(res)
    else:
        assert res.exit_code == 0, res.output
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_runs_show_reports_a_truncated_recording(home, dataset):
    res = rad2("sim", "run", "--dataset", dataset, "--planner", "constant_velocity", "--clips", 1, "--record", 1)
    assert res.exit_code == 0, res.output
    run = sorted((home / "runs").glob("*-sim-run-*"))[-1]
    info = json.loads((run / "run.json").read_text())
    assert info["packages"]["rerun-sdk"]  # the Rerun version is recorded with the run
    res = rad2("runs", "show", run.name)
    assert "recording.rrd (complete)" in res.stdout
    rrd = run / "recording.rrd"
    data = rrd.read_bytes()
    rrd.write_bytes(data[: len(data) * 2 // 3])
    res = rad2("runs", "show", run.name)
    assert res.exit_code == 0 and "TRUNCATED" in res.stdout


def test_killed_pretrain_is_reported(home, dataset):
    import os
    import signal

    env = {**os.environ, "RAD2_HOME": str(home)}
    p = subprocess.Popen([sys.executable, "-m", "rad2cli.cli.main", "pretrain", "--dataset", dataset, "--epochs", "500",
                          "--batch-size", "4", "--val-clips", "2"], env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        rrd = None
        while time.time() < deadline:
            found = list((home / "runs" / ".staging").glob("*-pretrain-*/recording.rrd"))
            if found and found[0].stat().st_size > 20_000:  # some training steps are in
                rrd = found[0]
                break
            time.sleep(0.5)
        assert rrd is not None, "pretraining did not start recording in time"
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    run_id = rrd.parent.name
    res = rad2("runs", "ls", "--status", "killed")
    assert run_id in res.stdout
    res = rad2("runs", "show", run_id)
    assert "status: killed" in res.stdout and "TRUNCATED" in res.stdout
