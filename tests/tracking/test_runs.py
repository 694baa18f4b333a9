import json
import signal
import subprocess
import sys

import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.tracking.runs import find_run, list_runs, read_metrics, start_run


def test_finished_run_moves_into_place(tmp_path):
    with start_run("pretrain", config={"lr": 1e-3}, seed=7, root=tmp_path, argv=["rad2", "pretrain"]) as run:
        assert run.path.parent.name == ".staging"
        run.log_metrics(1, {"loss": 2.0})
        run.log_metrics(2, {"loss": 1.5, "ade": 0.3})
        run.add_parent("datasets", "demo@abc")
    info = json.loads((tmp_path / run.id / "run.json").read_text())
    assert info["status"] == "finished" and info["seed"] == 7 and info["config"] == {"lr": 1e-3}
    assert info["parents"]["datasets"] == ["demo@abc"] and info["end"]
    assert "torch" in info["packages"] and "commit" in info["git"]
    m = read_metrics(tmp_path / run.id)
    assert sorted(m["name"]) == ["ade", "loss", "loss"] and m[m.name == "ade"].value.item() == 0.3
    assert find_run(run.id[:20], tmp_path)["id"] == run.id
    assert not list((tmp_path / ".staging").iterdir())


def test_run_records_its_linear_backend_and_threads(tmp_path):
    import torch

    from rad2cli.models.linear import linear_backend

    with linear_backend("aten"), start_run("eval", root=tmp_path, argv=["rad2", "eval"]) as run:
        pass
    info = json.loads((tmp_path / run.id / "run.json").read_text())
    assert info["numerics"] == {"linear": "aten", "torch_threads": torch.get_num_threads()}


def test_failure_interrupt_and_bad_input(tmp_path):
    with pytest.raises(ValueError):
        with start_run("a", root=tmp_path):
            raise ValueError("boom")
    with pytest.raises(KeyboardInterrupt):
        with start_run("b", root=tmp_path):
            raise KeyboardInterrupt
    with pytest.raises(Rad2InputError):
        with start_run("c", root=tmp_path):
            raise Rad2InputError("bad")
    runs = {r["command"]: r for r in list_runs(tmp_path)}
    assert runs["a"]["status"] == "failed" and "boom" in runs["a"]["error"]
    assert runs["b"]["status"] == "interrupted"
    assert "c" not in runs  # bad input leaves no run
    assert [r["command"] for r in list_runs(tmp_path, status="failed")] == ["a"]
    assert [r["command"] for r in list_runs(tmp_path, command="b")] == ["b"]


def test_sigkill_reported_as_killed(tmp_path):
    code = (
        "import time,sys; from rad2cli.tracking.runs import start_run\n"
        f"with start_run('slow', root={str(tmp_path)!r}):\n"
        "    print('started', flush=True); time.sleep(60)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "started"
    p.send_signal(signal.SIGKILL)
    p.wait()
    (r,) = list_runs(tmp_path)
    assert r["status"] == "killed"


def test_unknown_and_bad_run_ids(tmp_path):
    with pytest.raises(Rad2InputError, match="unknown run"):
        find_run("nope", tmp_path)
    with pytest.raises(Rad2InputError, match="invalid run name"):
        find_run("../etc", tmp_path)
