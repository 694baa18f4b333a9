"""``rad2 ablate``: grid parsing, cell reuse after a crash, the table over child results, and the CLI end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rad2cli import ablate as ab
from rad2cli.errors import Rad2InputError

METRICS = ab.TABLE_METRICS


# ------------------------------------------------------------------ grid parsing
def test_grids_and_presets_parse():
    assert ab.parse_grids(["candidates=8,16", "h_reuse=2,4"]) == (("candidates", ("8", "16")), ("h_reuse", ("2", "4")))
    assert ab.parse_grids([], "M") == (("candidates", ("8", "16", "32", "64", "128")),)
    assert ab.parse_grids(["h_reuse=4"], "M")[1] == ("h_reuse", ("4",))
    cfg = ab.AblateConfig(base="r", grid=ab.parse_grids(["candidates=8,16", "h_reuse=2,4"]))
    assert [c.label for c in cfg.cells()] == ["candidates=8 h_reuse=2", "candidates=8 h_reuse=4",
                                              "candidates=16 h_reuse=2", "candidates=16 h_reuse=4"]
    assert cfg.runner == "eval" and cfg.cells()[1].value("h_reuse") == "4"
    e = ab.cell_eval_config(cfg, cfg.cells()[3])
    assert (e.candidates, e.h_reuse) == (16, 4)


@pytest.mark.parametrize("specs,preset,needle", [
    (["width=1,2"], None, "unknown key 'width'"),
    (["candidates=8,big"], None, "candidates: 'big' is not a valid int"),
    (["candidates"], None, "--grid takes KEY=VALUE"),
    (["candidates=8,8"], None, "repeated"),
    ([], "nope", "unknown preset 'nope'"),
    ([], "group_size", "preset group_size needs rad2 rl"),
    (["rl.group_size=2,4"], None, "--grid rl.group_size needs rad2 rl"),
])
def test_bad_grids_are_one_line(specs, preset, needle, monkeypatch):
    monkeypatch.setitem(ab.RUNNERS, "rl", None)
    monkeypatch.setattr(ab, "load_rl_runner", lambda: None)
    with pytest.raises(Rad2InputError) as e:
        ab.parse_grids(specs, preset)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_config_checks():
    g = (("candidates", ("8",)),)
    with pytest.raises(Rad2InputError, match="nothing to vary"):
        ab.AblateConfig(base="r", grid=())
    with pytest.raises(Rad2InputError, match="--seeds"):
        ab.AblateConfig(base="r", grid=g, seeds=0)
    with pytest.raises(Rad2InputError, match="--clips-group"):
        ab.AblateConfig(base="r", grid=g, clips_group="hard")
    with pytest.raises(Rad2InputError, match="names a key twice"):
        ab.AblateConfig(base="r", grid=g + g)
    with pytest.raises(Rad2InputError, match=r"--set rl\.\* applies to rl cells"):
        ab.AblateConfig(base="r", grid=g, rl_set=("group_size=2",))
    # a cell whose EvalConfig cannot be built is refused before anything runs
    with pytest.raises(Rad2InputError, match="candidates"):
        ab.cell_eval_config(ab.AblateConfig(base="r", grid=g, eval_set=("candidates=x",)), ab.Cell(("candidates=8",)))


# ------------------------------------------------------------------ table assembly
def _closed_loop(policy: dict, planner: str = "generator") -> pd.DataFrame:
    rows = []
    for name, vals in ((planner, policy), ("pdm", {m: 0.5 for m in METRICS})):
        for part, shift in (("all", 0.0), ("safety", 0.01)):
            rows.append({"planner": name, "clips": part, "n": 4, **{m: v + shift for m, v in vals.items()}})
    return pd.DataFrame(rows)


def test_select_row_defaults_to_the_policy_and_the_group():
    t = _closed_loop({m: 0.2 for m in METRICS})
    assert ab.select_row(t)["CR"] == 0.2
    assert ab.select_row(t, "safety")["CR"] == pytest.approx(0.21)
    assert ab.select_row(t, planner="pdm")["CR"] == 0.5
    with pytest.raises(ValueError, match="efficiency"):
        ab.select_row(t, "efficiency")


def test_summary_mean_std_and_bold_best_by_hand():
    # cell A: CR 0.2 and 0.4 (mean 0.3, sample std 0.1414); cell B: CR 0.1 and 0.1; cell C failed
    rows = []
    for cell, seed, cr, ep in (("A", 0, 0.2, 0.9), ("A", 1, 0.4, 1.0), ("B", 0, 0.1, 0.5), ("B", 1, 0.1, 0.7)):
        rows.append({"cell": f"k={cell}", "k": cell, "seed": seed, "status": "finished", "run": f"r{cell}{seed}",
                     "error": "", **{m: 0.5 for m in METRICS}, "CR": cr, "EP-Mean": ep})
    rows.append({"cell": "k=C", "k": "C", "seed": 0, "status": "failed", "run": "", "error": "RuntimeError: boom",
                 **{m: math.nan for m in METRICS}})
    s = ab.summarize(pd.DataFrame(rows), ("k",))
    assert list(s["cell"]) == ["k=A", "k=B", "k=C"]
    assert s["CR"].tolist()[:2] == pytest.approx([0.3, 0.1])
    assert s["CR_std"][0] == pytest.approx(math.sqrt(0.02))  # ((0.1)^2 + (0.1)^2) / (2 - 1)
    assert s["EP-Mean"][0] == pytest.approx(0.95) and s["EP-Mean_std"][1] == pytest.approx(math.sqrt(0.02))
    assert list(s["seeds"]) == [2, 2, 0] and list(s["failed"]) == [0, 0, 1] and s["error"][2] == "RuntimeError: boom"
    best = ab.best_cells(s)
    assert best["CR"] == {1} and best["EP-Mean"] == {0}  # lower CR, higher EP
    assert best["Safety@1"] == {0, 1}  # ties are all bold; the failed cell never
    md = ab.to_markdown(s, ("k",))
    lines = md.splitlines()
    assert lines[0].startswith("| k | seeds | CR ↓ | AF-CR ↓ | Safety@1 ↑")
    a, b, c = lines[2:5]
    assert "| 0.300 ± 0.141 |" in a and "| **0.100 ± 0.000** |" in b and "| **0.950 ± 0.071** |" in a
    assert "failed" in c and "RuntimeError: boom" in c
    assert ab.format_cell(0.25, math.nan) == "0.250" and ab.format_cell(math.nan, math.nan) == "failed"


# ------------------------------------------------------------------ cell runs, reuse after a crash
class FakeRunner:
    """Writes an ordinary eval-like child run with a hand-made closed-loop table: CR = 1 / candidates + seed / 100."""

    def __init__(self):
        self.calls: list[tuple[str, int]] = []
        self.fail: set[tuple[str, int]] = set()
        self.interrupt: set[tuple[str, int]] = set()

    def __call__(self, job: ab.CellJob) -> str:
        from rad2cli.tracking.runs import start_run

        self.calls.append((job.cell.label, job.seed))
        with start_run("eval", config={"run": job.base, "ablate": job.tag}, seed=job.seed,
                       parents={"runs": [job.ablation, job.base]}) as run:
            if (job.cell.label, job.seed) in self.fail:
                raise RuntimeError("simulated crash")
            if (job.cell.label, job.seed) in self.interrupt:
                raise KeyboardInterrupt
            cr = 1.0 / job.eval_cfg.candidates + job.seed / 100
            (run.path / "results").mkdir()
            _closed_loop({**{m: 0.5 for m in METRICS}, "CR": cr}).to_parquet(run.path / "results" / "closed_loop.parquet")
            return run.id


def test_failed_cell_is_reported_and_only_it_reruns(rad2_home, base_run, monkeypatch):
    from rad2cli.tracking.runs import find_run, list_runs

    fake = FakeRunner()
    monkeypatch.setitem(ab.RUNNERS, "eval", fake)
    cfg = ab.AblateConfig(base=base_run, grid=(("candidates", ("2", "4")),), seeds=2)
    fake.fail = {("candidates=4", 1)}
    aid, summary, results = ab.ablate(cfg)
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
    aid2, summary2, results2 = ab.ablate(ab.resume_config(aid), resume=aid)
    assert fake.calls == [("candidates=4", 1)]
    assert results2["reused"].tolist() == [True, True, True, False]
    assert summary2["CR"].tolist() == pytest.approx([0.505, 0.255]) and summary2["failed"].tolist() == [0, 0]
    assert find_run(aid2)["parents"]["runs"] == [base_run, aid]
    # a re-run of the same command reuses everything; --fresh runs all again
    fake.calls.clear()
    ab.ablate(cfg)
    assert fake.calls == []
    ab.ablate(cfg, fresh=True)
    assert len(fake.calls) == 4


def test_interrupted_ablation_resumes_with_the_missing_cells(rad2_home, base_run, monkeypatch):
    from rad2cli.tracking.runs import list_runs

    fake = FakeRunner()
    monkeypatch.setitem(ab.RUNNERS, "eval", fake)
    cfg = ab.AblateConfig(base=base_run, grid=(("candidates", ("2", "4", "8")),))
    fake.interrupt = {("candidates=4", 0)}
    with pytest.raises(KeyboardInterrupt):
        ab.ablate(cfg)
    (aborted,) = list_runs(command="ablate")
    assert aborted["status"] == "interrupted"
    # the interrupted child is not reused; the cell never reached runs too
    fake.calls.clear()
    fake.interrupt = set()
    aid, summary, results = ab.ablate(ab.resume_config(aborted["id"]), resume=aborted["id"])
    assert fake.calls == [("candidates=4", 0), ("candidates=8", 0)]
    assert summary["CR"].tolist() == pytest.approx([0.5, 0.25, 0.125])
    # the plots and the Rerun curves are written
    run = rad2_home / "runs" / aid
    assert sorted(p.name for p in (run / "plots").glob("*.png")) == sorted(
        f"{m.replace('@', '_at_').replace('-', '_')}.png" for m in METRICS)
    from rerun.chunk import RrdReader

    crs = []
    for ch in RrdReader(run / "recording.rrd").stream().to_chunks():
        if ch.entity_path.lstrip("/") == "ablation/CR" and not ch.is_static:
            b = ch.to_record_batch()
            crs += [(t, v[0]) for t, v in zip(b.column("candidates").to_pylist(),
                                                 b.column(next(n for n in b.schema.names if n.endswith(":scalars"))).to_pylist())]
    assert crs == [(2, 0.5), (4, 0.25), (8, 0.125)]
    reader = RrdReader(run / "recording.rrd")
    names = set()
    for store in reader.blueprints():
        for ch in reader.stream(store=store).to_chunks():
            b = ch.to_record_batch()
            for n in b.schema.names:
                if n.endswith(":display_name"):
                    names |= {str(v[0]) for v in b.column(n).to_pylist() if v}
    assert {"CR vs candidates", "EP@1.0 vs candidates"} <= names  # one time-series tab per metric


def test_cli_base_without_generator_is_bad_input(rad2_home, base_run):
    res = _rad2("ablate", "--base", base_run, "--grid", "candidates=2")
    assert res.exit_code == 2 and "has no generator checkpoint" in res.stderr, res.output
    from rad2cli.tracking.runs import list_runs

    assert list_runs(command="ablate") == []  # nothing half-written


def test_killed_child_is_rerun(rad2_home, base_run, monkeypatch):
    """A child whose process died (staged, status running, dead pid) is not reused."""
    fake = FakeRunner()
    monkeypatch.setitem(ab.RUNNERS, "eval", fake)
    cfg = ab.AblateConfig(base=base_run, grid=(("candidates", ("2",)),))
    aid, _, results = ab.ablate(cfg)
    child = rad2_home / "runs" / results["run"][0]
    info = json.loads((child / "run.json").read_text())
    info.update(status="running", pid=2 ** 22 + 12345)  # no such process
    staged = rad2_home / "runs" / ".staging" / child.name
    child.rename(staged)
    (staged / "run.json").write_text(json.dumps(info))
    fake.calls.clear()
    ab.ablate(cfg)
    assert fake.calls == [("candidates=2", 0)]


def test_rl_cells_need_the_rl_runner(rad2_home, base_run, monkeypatch):
    monkeypatch.setitem(ab.RUNNERS, "rl", None)
    monkeypatch.setattr(ab, "load_rl_runner", lambda: None)
    cfg = ab.AblateConfig(base=base_run, grid=(("rl.group_size", ("2", "4")),))
    with pytest.raises(Rad2InputError, match="need rad2 rl"):
        ab.ablate(cfg)


def test_a_registered_rl_runner_gets_rl_and_eval_overrides(rad2_home, base_run, monkeypatch):
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class ToyRL:
        group_size: int = 4

    fake, seen = FakeRunner(), []

    def rl_runner(job):
        seen.append((job.rl_set + job.cell.rl, job.eval_cfg.candidates, job.budget))
        return fake(job)

    for d in (ab.RUNNERS, ab.RUNNER_CONFIGS, ab.RUNNER_COMMAND):
        monkeypatch.setitem(d, "rl", d.get("rl"))
    ab.register_runner("rl", rl_runner, ToyRL)
    grid = ab.parse_grids(["rl.group_size=2,8", "candidates=4"])
    assert grid == (("rl.group_size", ("2", "8")), ("candidates", ("4",)))
    with pytest.raises(Rad2InputError, match="group_size: 'x' is not a valid int"):
        ab.parse_grids(["rl.group_size=x"])
    _, summary, _ = ab.ablate(ab.AblateConfig(base=base_run, grid=grid, budget=1000))
    assert seen == [(("group_size=2",), 4, 1000), (("group_size=8",), 4, 1000)]
    assert summary["rl.group_size"].tolist() == ["2", "8"]
    # fixed rl settings (--set rl.KEY=V) come before the cell's own, and are part of the cell key
    seen.clear()
    ab.ablate(ab.AblateConfig(base=base_run, grid=grid, budget=1000, rl_set=("group_size=3",)))
    assert seen == [(("group_size=3", "group_size=2"), 4, 1000), (("group_size=3", "group_size=8"), 4, 1000)]
    with pytest.raises(Rad2InputError, match="group_size: 'x' is not a valid int"):
        ab.ablate(ab.AblateConfig(base=base_run, grid=grid, rl_set=("group_size=x",)))


def test_rl_presets_name_fields_of_rlconfig():
    cfg_mod = pytest.importorskip("rad2cli.rl.config", reason="rad2cli.rl.config is not there yet")
    from rad2cli.overrides import valid_keys

    keys = set(valid_keys(cfg_mod.RLConfig))
    for name, grid in ab.PRESETS.items():
        for key, values in grid:
            if key in ab.LABELLED_AXES:
                named = {a.partition("=")[0] for v in values for a in ab.LABELLED_AXES[key][v]}
            else:
                named = {key}
            rl = {k[len(ab.RL_PREFIX):] for k in named if k.startswith(ab.RL_PREFIX)}
            assert rl <= keys, (name, rl - keys)


# ------------------------------------------------------------------ the CLI
runner = CliRunner()


def _rad2(*args):
    from rad2cli.cli.main import app

    return runner.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("args,needle", [
    (["ablate", "--grid", "candidates=2"], "--base"),
    (["ablate", "--base", "nope", "--grid", "width=2,4"], "unknown key 'width'"),
    (["ablate", "--base", "nope", "--grid", "candidates=2,x"], "candidates: 'x' is not a valid int"),
    (["ablate", "--base", "nope", "--preset", "entropy"], "preset entropy needs rad2 rl"),
    (["ablate", "--base", "nope", "--grid", "candidates=2", "--set", "bogus=1"], "unknown key 'bogus'"),
    (["ablate", "--base", "nope", "--grid", "candidates=2"], "unknown run 'nope'"),
    (["ablate", "--base", "nope", "--preset", "M"], "unknown run 'nope'"),  # the preset parsed, then the run looked up
    (["ablate", "--resume", "nope"], "unknown run 'nope'"),
    (["ablate", "--base", "nope", "--grid", "candidates=2", "--clips-group", "hard"], "--clips-group"),
    (["ablate", "--base", "nope", "--grid", "candidates=2", "--set", "rl.group_size=2"], "applies to rl cells"),
])
def test_cli_bad_input_is_one_line_exit_2(rad2_home, args, needle, monkeypatch):
    monkeypatch.setitem(ab.RUNNERS, "rl", None)
    monkeypatch.setattr(ab, "load_rl_runner", lambda: None)
    res = _rad2(*args)
    lines = [l for l in res.stderr.splitlines() if l.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and needle in lines[0], res.output


def test_cli_end_to_end_on_a_tiny_pretrain_run(rad2_home):
    res = _rad2("ingest", "synthetic", "--clips", 6, "--seed", 3, "--name", "tiny", "--workers", 1)
    assert res.exit_code == 0, res.output
    res = _rad2("pretrain", "--dataset", "tiny", "--epochs", 1, "--max-steps", 2, "--batch-size", 8, "--val-clips", 2,
                "--model", "d_model=32", "--model", "num_heads=2", "--model", "dit_layers=1", "--model", "bev_stem_channels=8,16")
    assert res.exit_code == 0, res.output
    pre = sorted((rad2_home / "runs").glob("*-pretrain-*"))[-1].name
    res = _rad2("ablate", "--base", pre, "--grid", "candidates=2,4", "--clips", 2, "--set", "baselines=",
                "--set", "record=0", "--set", "sample_steps=2")
    assert res.exit_code == 0, res.output
    assert "candidates" in res.stdout and "EP@1.0" in res.stdout and "0 reused" in res.stdout
    (abl,) = sorted((rad2_home / "runs").glob("*-ablate-*"))
    s = pd.read_parquet(abl / "results" / "ablation.parquet")
    assert s["candidates"].tolist() == ["2", "4"] and s["failed"].tolist() == [0, 0]
    # each cell is an ordinary eval run whose table gives the summary's numbers
    for r in s.itertuples():
        cl = pd.read_parquet(rad2_home / "runs" / r.runs / "results" / "closed_loop.parquet")
        row = cl[(cl.planner == "generator") & (cl.clips == "all")].iloc[0]
        assert r.CR == pytest.approx(row["CR"])
        assert np.isclose(s.loc[r.Index, "EP@1.0"], row["EP@1.0"])
        info = json.loads((rad2_home / "runs" / r.runs / "run.json").read_text())
        assert info["config"]["candidates"] == int(r.candidates) and info["parents"]["runs"] == [abl.name, pre]
    assert (abl / "recording.rrd").is_file() and (abl / "plots" / "CR.png").is_file()
    # run again: both cells reused, nothing evaluated
    res = _rad2("ablate", "--base", pre, "--grid", "candidates=2,4", "--clips", 2, "--set", "baselines=",
                "--set", "record=0", "--set", "sample_steps=2")
    assert res.exit_code == 0 and "2 reused" in res.stdout, res.output
    assert len(list((rad2_home / "runs").glob("*-eval-*"))) == 2
    # --preset M parses (the grid it would run is checked before anything starts)
    assert ab.parse_grids([], "M")[0][1] == ("8", "16", "32", "64", "128")
