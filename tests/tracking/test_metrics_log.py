"""Metrics appended in parts: read-back mid-run, compaction, old single-file runs, kill -9."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.tracking.metrics_log import METRICS_SCHEMA, MetricsWriter, list_parts, part_name, read_metrics_table
from rad2cli.tracking.runs import find_run, read_metrics, start_run

REPO = Path(__file__).resolve().parents[2]


def _rows(t: pa.Table) -> list[tuple]:
    return list(zip(t["step"].to_pylist(), t["name"].to_pylist(), t["value"].to_pylist()))


def test_parts_appended_and_read_back_mid_run(tmp_path):
    with start_run("rl", root=tmp_path) as run:
        run.log_metrics(0, {"loss": 3.0, "eval/safety/CR": 0.5})
        run.flush_metrics()
        run.log_metrics(1, {"loss": 2.0})
        run.flush_metrics()
        run.flush_metrics()  # nothing pending: no empty part
        live = find_run(run.id, tmp_path)
        assert live["status"] == "running" and Path(live["path"]) == run.path
        assert [p.name for _, _, p in list_parts(run.path / "metrics")] == [part_name(0, 0), part_name(1, 1)]
        m = read_metrics(live["path"])
        assert list(zip(m.step, m.name, m.value)) == [(0, "loss", 3.0), (0, "eval/safety/CR", 0.5), (1, "loss", 2.0)]
        run.log_metrics(2, {"loss": 1.0})  # pending at the end: flushed by the run's end
    final = tmp_path / run.id
    assert _rows(read_metrics_table(final))[-1] == (2, "loss", 1.0)
    assert not (final / "metrics.parquet").exists()


def test_timer_flushes_when_logging_pauses(tmp_path):
    w = MetricsWriter(tmp_path / "metrics", flush_every_s=0.05)
    w.log(0, {"a": 1.0})
    deadline = time.monotonic() + 10.0  # generous: only waits for the background flush to happen
    while not list_parts(tmp_path / "metrics") and time.monotonic() < deadline:
        time.sleep(0.01)
    assert _rows(read_metrics_table(tmp_path)) == [(0, "a", 1.0)]
    assert w.pending == 0


def test_compaction_keeps_order_and_few_files(tmp_path):
    w = MetricsWriter(tmp_path / "metrics", fanout=4)
    expected = []
    for i in range(37):
        w.log(i, {"x": float(i), "y": -float(i)})
        expected += [(i, "x", float(i)), (i, "y", -float(i))]
        w.flush()
    # 37 flushes in base 4 = 2·16 + 1·4 + 1: two 16-parts, one 4-part, one single part.
    spans = [(a, b) for a, b, _ in list_parts(tmp_path / "metrics")]
    assert spans == [(0, 15), (16, 31), (32, 35), (36, 36)]
    assert _rows(read_metrics_table(tmp_path)) == expected
    w2 = MetricsWriter(tmp_path / "metrics", fanout=4)  # reopening continues the numbering
    w2.log(37, {"x": 37.0})
    w2.flush()
    assert list_parts(tmp_path / "metrics")[-1][:2] == (37, 37)


def test_interrupted_compaction_is_not_read_twice(tmp_path):
    w = MetricsWriter(tmp_path / "metrics", fanout=4)
    for i in range(3):
        w.log(i, {"x": float(i)})
        w.flush()
    keep = tmp_path / "keep"
    shutil.copytree(tmp_path / "metrics", keep)
    w.log(3, {"x": 3.0})
    w.flush()  # merges 0..3 and deletes the singles
    assert [(a, b) for a, b, _ in list_parts(tmp_path / "metrics")] == [(0, 3)]
    for p in keep.iterdir():  # a crash after the rename, before the deletes
        shutil.copy(p, tmp_path / "metrics" / p.name)
    assert _rows(read_metrics_table(tmp_path)) == [(i, "x", float(i)) for i in range(4)]


def test_old_single_file_runs_still_read(tmp_path):
    t = pa.table({"step": [1, 2], "name": ["loss", "loss"], "value": [2.0, 1.5]}, schema=METRICS_SCHEMA)
    pq.write_table(t, tmp_path / "metrics.parquet")
    assert _rows(read_metrics_table(tmp_path)) == [(1, "loss", 2.0), (2, "loss", 1.5)]
    assert read_metrics(tmp_path / "nowhere").empty


def test_corrupt_part_names_the_file(tmp_path):
    (tmp_path / "metrics").mkdir()
    (tmp_path / "metrics" / "part-00000.parquet").write_bytes(b"not parquet")
    with pytest.raises(Rad2InputError, match="part-00000.parquet"):
        read_metrics_table(tmp_path)


_LOGGER = r"""
import sys, time
from rad2cli.tracking.metrics_log import MetricsWriter
from rad2cli.tracking.runs import start_run
with start_run("rl", root=sys.argv[1]) as run:
    run._log = MetricsWriter(run.path / "metrics", flush_every_s=0.002, fanout=4)  # many parts, many merges
    print(run.path, flush=True)
    step = 0
    while True:
        run.log_metrics(step, {"loss": 1.0 / (step + 1), "reward": float(step)})
        step += 1
"""


@pytest.mark.parametrize("after_parts", [3, 40])
def test_sigkill_while_logging_leaves_readable_metrics(tmp_path, after_parts):
    p = subprocess.Popen([sys.executable, "-c", _LOGGER, str(tmp_path)], stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        run_path = Path(p.stdout.readline().strip())
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            parts = list_parts(run_path / "metrics")
            if parts and parts[-1][1] + 1 >= after_parts:
                break
            time.sleep(0.005)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    m = read_metrics(run_path)
    assert len(m) > 0
    for name in ("loss", "reward"):
        steps = m[m.name == name].step.tolist()
        assert steps == list(range(len(steps)))  # a prefix of what was logged: no gaps, no repeats
    r = m[m.name == "reward"]
    assert (r.value == r.step.astype(float)).all()
    assert find_run(run_path.name, tmp_path)["status"] == "killed"


def test_bad_input_leaves_no_run_even_with_metrics_pending(tmp_path):
    with pytest.raises(Rad2InputError):
        with start_run("x", root=tmp_path) as run:
            run._log = MetricsWriter(run.path / "metrics", flush_every_s=0.1)
            run.log_metrics(0, {"a": 1.0})  # a timer is now pending
            raise Rad2InputError("bad")
    time.sleep(0.3)  # past the timer's deadline: it must have been cancelled
    assert list((tmp_path / ".staging").iterdir()) == []
