"""``rad2 curate``: the screening rule on hand-made tables, split determinism, subsets
addressed from the CLI, a tiny end-to-end run and its bad input."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.recipes.curate import ScreenConfig, clip_statistics, report, screen, split, subsets_of

runner = CliRunner()


def _stats(**cols):
    n = len(next(iter(cols.values())))
    base = {"clip_id": [f"c{i}" for i in range(n)], "scenario": ["x"] * n, "reward_std": [0.5] * n, "reward_mean": [0.0] * n,
            "collision_share": [0.0] * n, "min_ttc": [3.0] * n, "rho_mean": [1.0] * n}
    base.update(cols)
    return pd.DataFrame(base)


def test_screening_rule_on_a_hand_made_table():
    s = _stats(reward_std=[0.01, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5],
               collision_share=[0.5, 0.25, 0.0, 0.0, 0.0, 0.0, 0.1],
               min_ttc=[0.0, 0.0, 0.8, 2.5, 2.5, 2.5, 0.0],
               rho_mean=[1.0, 1.0, 1.0, 0.5, 1.3, 1.0, 0.5])
    out = screen(s, ScreenConfig(std_threshold=0.05, ttc_margin_s=1.0, rho_min=0.95, rho_max=1.10, objective="outcome"))
    # c0 uniform; c1 collides; c2 under the TTC margin; c3 lags; c4 rushes; c5 on pace; c6 both → safety
    assert list(out.objective) == ["", "safety", "safety", "efficiency", "efficiency", "", "safety"]
    assert list(out.drop_reason) == ["uniform", "", "", "", "", "on pace", ""]


def test_category_objective_decides_first_then_filters_by_outcome():
    """The paper's order: objective from the category (family; else the expert's TTC), then
    a safety clip needs risk and an efficiency clip needs to be off pace."""
    from rad2cli.recipes.curate import clip_categories

    cfg = ScreenConfig(objective="category", category_ttc_s=3.0)
    cat = clip_categories(pd.Series(["lead_brake", "stop_and_go", "unknown", "unknown"]),
                          pd.Series([3.0, 0.5, 1.2, 3.0]), cfg)
    assert list(cat) == ["safety", "efficiency", "safety", "efficiency"]  # families win over the TTC
    s = _stats(scenario=["lead_brake", "lead_brake", "stop_and_go", "stop_and_go", "stop_and_go", "merge"],
               reward_std=[0.5, 0.5, 0.5, 0.5, 0.5, 0.01],
               collision_share=[0.0, 0.5, 0.5, 0.0, 0.0, 0.5],
               rho_mean=[0.5, 1.0, 1.0, 0.5, 1.0, 1.0])
    s["category"] = clip_categories(s.scenario, pd.Series([3.0] * 6), cfg)
    out = screen(s, cfg)
    # c0 safety family without risk (lags: outcome would call it efficiency) → dropped; c1 kept safety;
    # c2 an efficiency family that collides (outcome: safety) on pace → dropped; c3 lags → efficiency
    assert list(out.objective) == ["", "safety", "", "efficiency", "", ""]
    assert list(out.drop_reason) == ["no risk", "", "on pace", "", "on pace", "uniform"]
    assert list(screen(s, ScreenConfig(objective="outcome")).objective) == ["efficiency", "safety", "safety", "efficiency", "", ""]
    assert ScreenConfig().objective == "category"  # the paper's order is the default
    with pytest.raises(Exception, match="objective"):
        ScreenConfig(objective="vibes")


def test_statistics_from_rollouts():
    r = pd.DataFrame({"clip_id": ["a", "a", "b", "b"], "scenario": ["s", "s", "t", "t"],
                      "reward": [0.0, 1.0, 2.0, 2.0], "r_coll": [-1.0, 0.0, 0.0, 0.0], "r_eff": [1.0, 1.0, 2.0, 2.0],
                      "collided": [True, False, False, False], "min_ttc": [0.0, 2.0, 3.0, 2.5], "rho": [0.5, 1.5, 1, 1]})
    st = clip_statistics(r)
    assert list(st.clip_id) == ["a", "b"]
    np.testing.assert_allclose(st.reward_std, [0.5, 0.0])
    np.testing.assert_allclose(st.collision_share, [0.5, 0.0])
    np.testing.assert_allclose(st.min_ttc, [0.0, 2.5])
    np.testing.assert_allclose(st.rho_mean, [1.0, 1.0])


def test_split_is_disjoint_seeded_and_order_free():
    n = 40
    s = screen(_stats(collision_share=[0.5] * 25 + [0.0] * 15, rho_mean=[1.0] * 25 + [0.5] * 15,
                      reward_std=[0.5] * n), ScreenConfig(objective="outcome"))
    a = split(s, eval_clips=8, seed=1)
    subs = subsets_of(a)
    assert {k: len(v) for k, v in subs.items()} == {"safety/train": 17, "safety/eval": 8,
                                                     "efficiency/train": 8, "efficiency/eval": 7}
    allc = [c for v in subs.values() for c in v]
    assert len(allc) == len(set(allc)) == n
    b = split(s.iloc[::-1].reset_index(drop=True), eval_clips=8, seed=1)
    assert subsets_of(b) == subs  # the same clips whatever the table order
    assert subsets_of(split(s, 8, seed=2)) != subs
    rep = report(a)
    assert rep.set_index("set").clips.to_dict()["kept"] == n


def _rad2(home, monkeypatch, *args):
    monkeypatch.setenv("RAD2_HOME", str(home))
    return runner.invoke(app, [str(a) for a in args])


def test_tiny_curate_end_to_end(tiny_chain, monkeypatch):
    home, pre = tiny_chain["home"], tiny_chain["pretrain"]
    args = ["curate", "--dataset", "tiny", "--generator", pre, "--rollouts", 3, "-M", 6, "-K", 2, "--eval-clips", 2,
            "--std-threshold", 0.0, "--rho-min", 0.999, "--rho-max", 1.001, "--name", "cur"]
    res = _rad2(home, monkeypatch, *args)
    assert res.exit_code == 0, res.output
    from rad2cli.data.store import open_dataset

    monkeypatch.setenv("RAD2_HOME", str(home))
    ds = open_dataset("cur")
    subs = ds.subsets
    assert set(subs) == {"safety/train", "safety/eval", "efficiency/train", "efficiency/eval"}
    assert sum(len(v) for v in subs.values()) == len(ds)
    assert ds.manifest["curation"]["generator_run"] == pre and ds.manifest["parents"][0].startswith("tiny@")
    run = sorted(p for p in (home / "runs").iterdir() if "-curate-" in p.name)[-1]
    assert (run / "reward_std.png").is_file() and (run / "results" / "curation.md").is_file()
    # same seed -> the same version; the subsets are addressable from other commands
    res = _rad2(home, monkeypatch, *args)
    assert res.exit_code == 0 and open_dataset("cur").version == ds.version
    some = next(k for k, v in subs.items() if v)
    res = _rad2(home, monkeypatch, "sim", "run", "--dataset", f"cur@{ds.version}:{some}", "--planner", "constant_velocity",
                "--record", 0)
    assert res.exit_code == 0, res.output
    assert f"| {len(subs[some])} |" in res.output.replace("│", "|") or str(len(subs[some])) in res.output
    res = _rad2(home, monkeypatch, "datasets", "show", f"cur:{some}")
    assert res.exit_code == 0 and some in res.output


def test_curate_by_category_from_the_cli(tiny_chain, monkeypatch):
    home, pre = tiny_chain["home"], tiny_chain["pretrain"]
    res = _rad2(home, monkeypatch, "curate", "--dataset", "tiny", "--generator", pre, "--rollouts", 2, "-M", 4, "-K", 1,
                "--eval-clips", 1, "--std-threshold", 0.0, "--objective", "category", "--name", "curcat")
    assert res.exit_code in (0, 2), res.output
    run = sorted(p for p in (home / "runs").iterdir() if "-curate-" in p.name)[-1]
    table = pd.read_parquet(run / "results" / "clips.parquet")
    assert {"category", "expert_min_ttc"} <= set(table.columns) and table.expert_min_ttc.between(0, 3).all()
    from rad2cli.data.objectives import scenario_objective

    fam = table.scenario.map(scenario_objective)
    assert (table.category[fam != "other"] == fam[fam != "other"]).all()
    kept = table[table.objective != ""]
    assert (kept.objective == kept.category).all()


@pytest.mark.parametrize("args, needle", [
    (["--generator", "nosuchrun"], "unknown run"),
    (["--std-threshold", 99.0], "keeps no clip"),
    (["--rollouts", 1], "rollouts"),
])
def test_bad_input(tiny_chain, monkeypatch, args, needle):
    home = tiny_chain["home"]
    base = {"--dataset": "tiny", "--generator": tiny_chain["pretrain"], "-M": 4, "-K": 1, "--rollouts": 2, "--clips": 4}
    for k, v in zip(args[::2], args[1::2]):
        base[k] = v
    before = sorted(p.name for p in (home / "datasets").iterdir())
    res = _rad2(home, monkeypatch, "curate", *[x for kv in base.items() for x in kv])
    assert res.exit_code == 2 and needle in res.stderr, res.output
    assert len([l for l in res.stderr.splitlines() if l.strip()]) == 1
    assert sorted(p.name for p in (home / "datasets").iterdir()) == before


def test_unknown_subset_and_non_generator_run(tiny_chain, monkeypatch):
    home = tiny_chain["home"]
    res = _rad2(home, monkeypatch, "sim", "run", "--dataset", "tiny:safety/eval", "--planner", "pdm")
    assert res.exit_code == 2 and "no subset" in res.stderr
    ingest = sorted(p.name for p in (home / "runs").iterdir() if "-ingest-" in p.name)[0]
    res = _rad2(home, monkeypatch, "curate", "--dataset", "tiny", "--generator", ingest)
    assert res.exit_code == 2 and "no generator checkpoint" in res.stderr


def test_view_of_a_curated_clip_carries_its_statistics(tiny_chain, monkeypatch, tmp_path):
    from rad2cli.data.store import open_dataset

    home = tiny_chain["home"]
    monkeypatch.setenv("RAD2_HOME", str(home))
    res = runner.invoke(app, ["curate", "--dataset", "tiny", "--generator", tiny_chain["pretrain"], "--rollouts", "2",
                              "-M", "4", "-K", "1", "--eval-clips", "1", "--std-threshold", "0", "--rho-min", "0.999",
                              "--rho-max", "1.001", "--name", "curv"])
    assert res.exit_code == 0, res.output
    ds = open_dataset("curv")
    cid = ds.clip_ids[0]
    st = ds.clip_statistics(cid)
    assert st["clip_id"] == cid and st["rollouts"] == 2 and st["objective"] in ("safety", "efficiency")
    assert open_dataset("tiny").clip_statistics(cid) == {}


def test_a_curate_run_saves_its_config_and_re_runs_from_it(tiny_chain, monkeypatch):
    """config.toml holds the resolved CurateConfig (the screening rule as a [screen] table)
    and the run's dataset, generator, name and seed; ``rad2 curate --config`` gives the same
    table and dataset version; --set and named options win over the file."""
    home, pre = tiny_chain["home"], tiny_chain["pretrain"]
    seen = {p.name for p in (home / "runs").glob("*-curate-*")}

    def new_run(*args):
        res = _rad2(home, monkeypatch, "curate", *args)
        assert res.exit_code == 0, res.output
        (p,) = [p for p in (home / "runs").glob("*-curate-*") if p.name not in seen]
        seen.add(p.name)
        return p

    first = new_run("--dataset", "tiny", "--generator", pre, "--rollouts", 2, "-M", 4, "-K", 1, "--eval-clips", 1,
                    "--clips", 8, "--std-threshold", 0.0, "--set", "screen.rho_min=0.999", "--rho-max", 1.001,
                    "--name", "curc", "--seed", 2, "--record", 0)
    text = (first / "config.toml").read_text()
    assert "\n[screen]\n" in text and "rho_min = 0.999" in text and "rho_max = 1.001" in text
    assert f'generator = "{pre}"' in text and 'name = "curc"' in text and "seed = 2" in text
    from rad2cli.data.store import open_dataset

    version = open_dataset("curc").version
    second = new_run("--config", first / "config.toml")
    pd.testing.assert_frame_equal(pd.read_parquet(first / "results" / "clips.parquet"),
                                  pd.read_parquet(second / "results" / "clips.parquet"))
    a, b = (json.loads((p / "run.json").read_text()) for p in (first, second))
    assert a["config"] == b["config"] and b["seed"] == 2 and open_dataset("curc").version == version
    third = new_run("--config", first / "config.toml", "--set", "screen.rho_min=0.5", "--rho-min", 0.9,
                    "--set", "rollouts=3")
    c = json.loads((third / "run.json").read_text())["config"]
    assert c["screen"]["rho_min"] == 0.9 and c["rollouts"] == 3 and c["screen"]["rho_max"] == 1.001
    res = _rad2(home, monkeypatch, "curate", "--generator", pre)
    assert res.exit_code == 2 and "--dataset" in res.stderr


def test_progress_counts_every_planner_run(tiny_chain, monkeypatch):
    """The rollouts stage's total is what its advances add up to; --objective category
    adds a log replay per clip (it once read 200 % at the end)."""
    from rad2cli.recipes.curate import CurateConfig, ScreenConfig, curate

    monkeypatch.setenv("RAD2_HOME", str(tiny_chain["home"]))
    seen = {"total": None, "done": 0}

    def on_event(kind, info):
        if kind == "stage" and info["name"] == "curate: rollouts":
            seen["total"] = info["total"]
        elif kind == "advance" and seen["total"] is not None:
            seen["done"] += info["n"]

    cfg = CurateConfig(rollouts=2, candidates=4, sample_steps=1, eval_clips=1, clips=6,
                       screen=ScreenConfig(std_threshold=0.0, objective="category"))
    try:
        curate("tiny", tiny_chain["pretrain"], cfg, name="curprog", on_event=on_event)
    except Exception as e:  # a tiny source may keep no clip; the rollouts ran all the same
        assert "keeps no clip" in str(e)
    assert seen["total"] == 6 * 2 and seen["done"] == seen["total"]
