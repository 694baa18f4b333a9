"""gc: dry run by default, never deletes what a kept run or dataset names as parent."""

from __future__ import annotations

import pytest

from fake_runs import chain, make_dataset, make_run
from rad2cli.errors import Rad2InputError
from rad2cli.tracking.gc import apply_gc, folder_bytes, parse_age, plan_gc
from rad2cli.tracking.runs import list_runs

NOW = 1767232800.0 + 10 * 86400  # 2026-01-11T02:00:00Z, ten days after the fake runs


def _plan(h, **kw):
    return plan_gc(runs_root=h / "runs", datasets_root=h / "datasets", now=NOW, **kw)


def test_parse_age():
    assert parse_age("7d") == 7 * 86400 and parse_age("12h") == 43200 and parse_age("1.5m") == 90
    with pytest.raises(Rad2InputError, match="invalid age"):
        parse_age("7 days")


def test_dry_run_protects_parents(tmp_path):
    r = chain(tmp_path)
    before = {i["id"] for i in list_runs(tmp_path / "runs")}
    plan = _plan(tmp_path)
    assert [(i.kind, i.ref) for i in plan.delete] == [("run", r["lone"])]
    assert [(i.ref, i.why) for i in plan.protected] == [(r["bad_pre"], f"named by run {r['bad_eval']}")]
    lone = tmp_path / "runs" / r["lone"]
    assert plan.bytes == folder_bytes(lone) and plan.bytes > 2000  # 2000 payload bytes + run.json
    assert {i["id"] for i in list_runs(tmp_path / "runs")} == before  # planning deletes nothing
    freed = apply_gc(plan)
    assert freed == plan.bytes and not lone.exists()
    assert {i["id"] for i in list_runs(tmp_path / "runs")} == before - {r["lone"]}
    assert not [p for p in (tmp_path / "runs").iterdir() if p.name.startswith(".gc-")]


def test_protection_is_transitive_and_covers_datasets(tmp_path):
    # failed curate wrote cur@v9; a kept rl used cur@v9 -> both the dataset and the failed run stay
    make_run(tmp_path, "ingest", "ingest synthetic", outputs={"datasets": ["demo@v1"]})
    make_dataset(tmp_path, "demo", "v1", run_id="ingest")
    make_run(tmp_path, "cur-bad", "curate", status="failed", parents={"datasets": ["demo@v1"]},
             outputs={"datasets": ["cur@v9"]})
    make_dataset(tmp_path, "cur", "v9", parents=["demo@v1"], run_id="cur-bad")
    make_run(tmp_path, "pre-killed", "pretrain", status="running", pid=2**22 + 12345, staged=True,
             parents={"datasets": ["demo@v1"]})
    make_run(tmp_path, "rl", "rl", parents={"datasets": ["cur@v9"], "runs": ["pre-killed"]})
    # an orphan: failed curate whose dataset nobody uses -> both go
    make_run(tmp_path, "cur-orphan", "curate", status="failed", outputs={"datasets": ["orph@v1"]})
    make_dataset(tmp_path, "orph", "v1", run_id="cur-orphan", payload_bytes=777)
    plan = _plan(tmp_path)
    assert sorted((i.kind, i.ref) for i in plan.delete) == [("dataset", "orph@v1"), ("run", "cur-orphan")]
    kept = {i.ref: i.why for i in plan.protected}
    assert kept == {"cur@v9": "named by run rl", "cur-bad": "named by dataset cur@v9",
                    "pre-killed": "named by run rl"}
    apply_gc(plan)
    assert not (tmp_path / "datasets" / "orph").exists()  # the empty name folder goes too
    assert (tmp_path / "datasets" / "cur" / "v9").is_dir() and (tmp_path / "runs" / "cur-bad").is_dir()
    assert (tmp_path / "runs" / ".staging" / "pre-killed").is_dir()


def test_filters(tmp_path):
    make_run(tmp_path, "old", status="failed", start="2026-01-01T00:00:00Z", end="2026-01-01T00:10:00Z")
    make_run(tmp_path, "new", status="failed", start="2026-01-10T23:00:00Z", end="2026-01-11T00:00:00Z")
    make_run(tmp_path, "done", status="finished", start="2026-01-01T00:00:00Z")
    assert [i.ref for i in _plan(tmp_path, older_than_s=parse_age("7d")).delete] == ["old"]
    assert [i.ref for i in _plan(tmp_path).delete] == ["new", "old"]
    assert [i.ref for i in _plan(tmp_path, statuses=("finished",)).delete] == ["done"]
    with pytest.raises(Rad2InputError, match="running"):
        _plan(tmp_path, statuses=("running",))
    with pytest.raises(Rad2InputError, match="unknown status"):
        _plan(tmp_path, statuses=("bogus",))
