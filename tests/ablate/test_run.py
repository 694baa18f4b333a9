"""``rad2cli.ablate.run``: a failed cell is reported and only it reruns, reuse after a crash or
Ctrl-C, rl cells get their overrides, and cells a dying backend lost are reported failed.

The cells are hand-made (:mod:`fake_cells`, substituted in ``cells.RUNNERS``), so nothing is evaluated."""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import pandas as pd
import pytest
from fake_cells import METRICS, FakeRunner, toy_runner

from rad2cli.ablate import cells, run
from rad2cli.ablate.grid import AblateConfig, parse_grids
from rad2cli.errors import Rad2InputError


def test_failed_cell_is_reported_and_only_it_reruns(rad2_home, base_run, monkeypatch):
    from rad2cli.tracking.runs import find_run, list_runs

    fake = FakeRunner()
    monkeypatch.setitem(cells.RUNNERS, "eval", fake)
    cfg = AblateConfig(base=base_run, grid=(("candidates", ("2", "4")),), seeds=2)
    fake.fail = {("candidates=4", 1)}
    aid, summary, results = run.ablate(cfg)
    assert len(fake.calls) == 4
    assert list(results["status"]) == ["finished", "finished", "finished", "failed"]
    assert summary["failed"].tolist() == [0, 1] and summary["seeds"].tolist() == [2, 1]
    assert summary["CR"].tolist() == pytest.approx([0.505, 0.25])  # (0.5 + 0.51) / 2; 0.25 from seed 0 only
    md = (rad2_home / "runs" / aid / "results" / "ablation.md").read_text()
    assert "1 failed: RuntimeError: simulated crash" in md
    assert pd.read_parquet(rad2_home / "runs" / aid / "results" / "ablation.parquet")["CR"].tolist() == pytest.approx([0.505, 0.25])
    # children name the ablation and the base as parents, and carry their cell in the config
    kids = [i for i in list_runs(command="eval") if aid in i["parents"]["runs"]]
    assert len(kids) == 4 and all(k["parents"]["runs"] == [aid, base_run] for k in kids)
    assert {k["config"]["ablate"]["cell"] for k in kids} == {"candidates=2", "candidates=4"}
    # resume: only the failed cell runs again
    fake.calls.clear()
    fake.fail = set()
    aid2, summary2, results2 = run.ablate(run.resume_config(aid), resume=aid)
    assert fake.calls == [("candidates=4", 1)]
    assert results2["reused"].tolist() == [True, True, True, False]
    assert summary2["CR"].tolist() == pytest.approx([0.505, 0.255]) and summary2["failed"].tolist() == [0, 0]
    assert find_run(aid2)["parents"]["runs"] == [base_run, aid]
    # a re-run of the same command reuses everything; --fresh runs all again
    fake.calls.clear()
    run.ablate(cfg)
    assert fake.calls == []
    run.ablate(cfg, fresh=True)
    assert len(fake.calls) == 4


def test_interrupted_ablation_resumes_with_the_missing_cells(rad2_home, base_run, monkeypatch):
    from rad2cli.tracking.runs import list_runs

    fake = FakeRunner()
    monkeypatch.setitem(cells.RUNNERS, "eval", fake)
    cfg = AblateConfig(base=base_run, grid=(("candidates", ("2", "4", "8")),))
    fake.interrupt = {("candidates=4", 0)}
    with pytest.raises(KeyboardInterrupt):
        run.ablate(cfg)
    (aborted,) = list_runs(command="ablate")
    assert aborted["status"] == "interrupted"
    # the interrupted child is not reused; the cell never reached runs too
    fake.calls.clear()
    fake.interrupt = set()
    aid, summary, results = run.ablate(run.resume_config(aborted["id"]), resume=aborted["id"])
    assert fake.calls == [("candidates=4", 0), ("candidates=8", 0)]
    assert summary["CR"].tolist() == pytest.approx([0.5, 0.25, 0.125])
    # the plots and the Rerun curves are written
    out = rad2_home / "runs" / aid
    assert sorted(p.name for p in (out / "plots").glob("*.png")) == sorted(
        f"{m.replace('@', '_at_').replace('-', '_')}.png" for m in METRICS)
    from rerun.chunk import RrdReader

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "viz"))
    from blueprints import blueprint_display_names

    crs = []
    for ch in RrdReader(out / "recording.rrd").stream().to_chunks():
        if ch.entity_path.lstrip("/") == "ablation/CR" and not ch.is_static:
            b = ch.to_record_batch()
            crs += [(t, v[0]) for t, v in zip(b.column("candidates").to_pylist(),
                                                 b.column(next(n for n in b.schema.names if n.endswith(":scalars"))).to_pylist())]
    assert crs == [(2, 0.5), (4, 0.25), (8, 0.125)]
    names = blueprint_display_names(out / "recording.rrd")
    assert {"CR vs candidates", "EP@1.0 vs candidates"} <= names  # one time-series tab per metric


def test_killed_child_is_rerun(rad2_home, base_run, monkeypatch):
    """A child whose process died (staged, status running, dead pid) is not reused."""
    fake = FakeRunner()
    monkeypatch.setitem(cells.RUNNERS, "eval", fake)
    cfg = AblateConfig(base=base_run, grid=(("candidates", ("2",)),))
    aid, _, results = run.ablate(cfg)
    child = rad2_home / "runs" / results["run"][0]
    info = json.loads((child / "run.json").read_text())
    info.update(status="running", pid=2 ** 22 + 12345)  # no such process
    staged = rad2_home / "runs" / ".staging" / child.name
    child.rename(staged)
    (staged / "run.json").write_text(json.dumps(info))
    fake.calls.clear()
    run.ablate(cfg)
    assert fake.calls == [("candidates=2", 0)]


def test_the_rl_runner_gets_rl_and_eval_overrides(rad2_home, base_run, monkeypatch):
    fake, seen = FakeRunner(), []

    def rl_runner(job):
        seen.append((job.rl_set + job.cell.rl, job.eval_cfg.candidates, job.budget))
        return fake(job)

    monkeypatch.setitem(cells.RUNNERS, "rl", rl_runner)
    grid = parse_grids(["rl.group_size=2,8", "candidates=4"])
    assert grid == (("rl.group_size", ("2", "8")), ("candidates", ("4",)))
    with pytest.raises(Rad2InputError, match="group_size: 'x' is not a valid int"):
        parse_grids(["rl.group_size=x"])
    _, summary, _ = run.ablate(AblateConfig(base=base_run, grid=grid, budget=1000))
    assert seen == [(("group_size=2",), 4, 1000), (("group_size=8",), 4, 1000)]
    assert summary["rl.group_size"].tolist() == ["2", "8"]
    # fixed rl settings (--set rl.KEY=V) come before the cell's own, and are part of the cell key
    seen.clear()
    run.ablate(AblateConfig(base=base_run, grid=grid, budget=1000, rl_set=("group_size=3",)))
    assert seen == [(("group_size=3", "group_size=2"), 4, 1000), (("group_size=3", "group_size=8"), 4, 1000)]
    with pytest.raises(Rad2InputError, match="group_size: 'x' is not a valid int"):
        run.ablate(AblateConfig(base=base_run, grid=grid, rl_set=("group_size=x",)))


# ------------------------------------------------------------------ a backend that dies under the driver
class DyingBackend:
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

    monkeypatch.setitem(cells.RUNNERS, "eval", toy_runner)
    dying = DyingBackend(1, RuntimeError("the actor died unexpectedly"))
    monkeypatch.setattr(backends, "make_backend", lambda *a, **k: dying)
    cfg = AblateConfig(base=base_run, grid=(("candidates", ("2", "4", "8")),))
    aid, summary, results = run.ablate(cfg, backend="ray")
    # the items are plain cell descriptions (no model, no config object), a few hundred bytes each
    assert [t.assignments for t in dying.items] == [("candidates=2",), ("candidates=4",), ("candidates=8",)]
    assert all(isinstance(t, cells.CellTask) and len(pickle.dumps(t)) < 2000 for t in dying.items)
    assert {t.home for t in dying.items} == {str(rad2_home.resolve())}
    assert list(results["status"]) == ["finished", "failed", "failed"]
    assert set(results["error"][1:]) == {"RuntimeError: the actor died unexpectedly"}
    assert summary["CR"].tolist()[0] == pytest.approx(0.5) and summary["failed"].tolist() == [0, 1, 1]
    from rad2cli.tracking.runs import find_run

    assert find_run(aid)["status"] == "finished" and find_run(aid)["config"]["backend"] == "ray"
    # resume (local): only the two lost cells run
    monkeypatch.setattr(backends, "make_backend", lambda *a, **k: backends.LocalBackend())
    _, summary2, results2 = run.ablate(run.resume_config(aid), resume=aid)
    assert results2["reused"].tolist() == [True, False, False]
    assert summary2["CR"].tolist() == pytest.approx([0.5, 0.25, 0.125])


def test_ctrl_c_in_the_ray_driver_marks_the_ablation_interrupted(rad2_home, base_run, monkeypatch):
    import rad2cli.backends as backends
    from rad2cli.tracking.runs import list_runs

    monkeypatch.setitem(cells.RUNNERS, "eval", toy_runner)
    monkeypatch.setattr(backends, "make_backend", lambda *a, **k: DyingBackend(1, KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        run.ablate(AblateConfig(base=base_run, grid=(("candidates", ("2", "4")),)), backend="ray")
    (aborted,) = list_runs(command="ablate")
    assert aborted["status"] == "interrupted"


def test_the_package_reexports_what_users_import():
    import rad2cli.ablate as ab
    from rad2cli.ablate import grid, summary

    assert ab.ablate is run.ablate and ab.resume_config is run.resume_config and ab.CellTask is cells.CellTask
    assert ab.PRESETS is grid.PRESETS and ab.AblateConfig is AblateConfig and ab.print_summary is summary.print_summary
    assert ab.RUNNERS is cells.RUNNERS and all(hasattr(ab, name) for name in ab.__all__)


@pytest.mark.parametrize("kw, keys", [
    (dict(grid=(("candidates", ("4", "8")),)), ["121f6f334b7a9a52", "e0530ee8bc3e372b"]),
    (dict(grid=(("candidates", ("4", "8")),), eval_set=("device=cuda", "backend=local", "workers=3", "batch=16")),
     ["e198812cad3a6953", "679dc4b939e8540d"]),
    (dict(grid=(("rl.h_reuse", ("4", "8")),), budget=2, dataset="demo-curated:eval", rl_set=("device=cpu", "batches=3")),
     ["c20e83127d1a335d", "a8928576b187e14c"]),
])
def test_cell_keys_of_earlier_ablations_are_unchanged(kw, keys):
    """Keys computed by the tree before the execution settings were grouped
    (``rad2cli.backends.Execution``): finished cells of earlier ablations are still reused.
    Not in the key: batch, record, backend, ray_address, workers, and device "cpu"."""
    from rad2cli.ablate.grid import Cell, cell_eval_config

    cfg = AblateConfig(base="20240101-000000-pretrain-abcd", **kw)
    key, values = cfg.grid[0]
    cells_ = [Cell((f"{key}={v}",)) for v in values]
    assert [run.cell_key(cfg, cfg.base, c, 0, cell_eval_config(cfg, c)) for c in cells_] == keys
