"""Rollout and metrics tables (rad2cli.sim.results) on a hand-made rollout record with
hand-computed CR, AF-CR, Safety@k, EP and rewards; the Parquet + Markdown files."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rad2cli.sim.env import RolloutResult
from rad2cli.sim.results import CLOSED_LOOP_NAMES, metrics_table, rollout_table, to_markdown, write_tables
from rad2cli.sim.scene import pack_scenes

# four rollouts: per-step TTC over steps 0..4 (step 0, the logged start, is not the policy's)
TTC = np.array([
    [0.2, 3.0, 1.0, 0.0, np.nan],  # collides (at fault) at step 3
    [0.2, 3.0, 0.5, 2.0, 3.0],  # a near miss: min TTC 0.5 s
    [3.0, 3.0, 1.5, 3.0, 3.0],  # min TTC 1.5 s
    [3.0, 3.0, 3.0, 3.0, 3.0],  # never under the horizon
])
PROGRESS = np.array([10.0, 20.0, 30.0, 19.0])  # expert 20 m each: rho 0.5, 1.0, 1.5, 0.95
SCENARIOS = ("lead_brake", "cut_in", "slow_lead", "unknown")  # safety, safety, efficiency, other


@pytest.fixture
def scene(clip_factory):
    return pack_scenes([clip_factory(f"c{i}", scenario=s) for i, s in enumerate(SCENARIOS)])


def _result() -> RolloutResult:
    B, T = TTC.shape
    last = np.array([3, 4, 4, 4])
    mask = (np.arange(T)[None] > 0) & (np.arange(T)[None] <= last[:, None])
    collided = np.array([True, False, False, False])
    min_ttc = np.where(collided, 0.0, np.where(mask, TTC, np.inf).min(1))
    return RolloutResult(
        scene_idx=np.arange(B), steps=last, collided=collided, at_fault=collided.copy(),
        collision_step=np.array([3, -1, -1, -1]), off_road=np.array([False, False, True, False]),
        min_ttc=min_ttc, ttc=TTC.copy(), progress=PROGRESS.copy(), expert_progress=np.full(B, 20.0),
        decisions=np.array([1, 2, 2, 2]), start=np.zeros(B, np.int64), replans=np.array([0, 1, 0, 0]),
        t_max_s=3.0, step_mask=mask)


def test_rollout_table_rows_outcomes_and_rewards(scene):
    df = rollout_table(scene, _result(), planner="hand")
    assert df.columns[0] == "planner" and (df.planner == "hand").all()
    assert df.clip_id.tolist() == ["c0", "c1", "c2", "c3"]
    assert df.group.tolist() == ["safety", "safety", "efficiency", "other"]
    assert df.rollout.tolist() == [0, 0, 0, 0] and df.env.tolist() == [0, 1, 2, 3]
    assert df.collided.tolist() == [True, False, False, False] and df.at_fault.tolist() == [True, False, False, False]
    assert df.replans.tolist() == [0, 1, 0, 0] and df.decisions.tolist() == [1, 2, 2, 2]
    np.testing.assert_allclose(df.min_ttc, [0.0, 0.5, 1.5, 3.0])
    np.testing.assert_allclose(df.rho, [0.5, 1.0, 1.5, 0.95])
    # r_coll = min over steps >= 1 of TTC - 3 (step 0's 0.2 s is ignored)
    np.testing.assert_allclose(df.r_coll, [-3.0, -2.5, -1.5, 0.0])
    # r_eff = min(rho - 1.05, 0) + min(1.10 - rho, 0) + 1
    np.testing.assert_allclose(df.r_eff, [0.45, 0.95, 0.6, 0.9])
    np.testing.assert_allclose(df.reward, df.r_coll + df.r_eff)
    # a caller's objective overrides the scenario hint; rollout indices pass through
    df = rollout_table(scene, _result(), groups={"c3": "efficiency"}, rollout_idx=np.array([0, 1, 2, 3]))
    assert "planner" not in df.columns
    assert df.group.tolist() == ["safety", "safety", "efficiency", "efficiency"] and df.rollout.tolist() == [0, 1, 2, 3]


def test_metrics_table_by_objective_group(scene):
    m = metrics_table(rollout_table(scene, _result(), planner="hand"))
    assert m.clips.tolist() == ["all", "safety", "efficiency", "other"] and m.n.tolist() == [4, 2, 1, 1]
    assert set(CLOSED_LOOP_NAMES) <= set(m.columns)
    row = m.set_index("clips")
    expected = {  # hand-computed from the four rollouts above
        "all": {"CR": 0.25, "AF-CR": 0.25, "Safety@1": 0.5, "Safety@2": 0.25, "EP-Mean": 0.9875,
                "EP-Mean-clip": 0.8625, "EP@1.0": 0.5, "EP@0.9": 0.75, "OR": 0.25, "reward": (-2.55 - 1.55 - 0.9 + 0.9) / 4},
        "safety": {"CR": 0.5, "AF-CR": 0.5, "Safety@1": 0.0, "Safety@2": 0.0, "EP-Mean": 0.75,
                   "EP-Mean-clip": 0.75, "EP@1.0": 0.5, "EP@0.9": 0.5, "OR": 0.0, "reward": -2.05},
        "efficiency": {"CR": 0.0, "AF-CR": 0.0, "Safety@1": 1.0, "Safety@2": 0.0, "EP-Mean": 1.5,
                       "EP-Mean-clip": 1.0, "EP@1.0": 1.0, "EP@0.9": 1.0, "OR": 1.0, "reward": -0.9},
        "other": {"CR": 0.0, "Safety@1": 1.0, "Safety@2": 1.0, "EP-Mean": 0.95, "EP@1.0": 0.0, "EP@0.9": 1.0,
                  "reward": 0.9},
    }
    for part, vals in expected.items():
        for k, v in vals.items():
            assert row.loc[part, k] == pytest.approx(v), (part, k)


def test_metrics_table_per_planner_and_without_keys(scene):
    a = rollout_table(scene, _result(), planner="a")
    b = rollout_table(scene, _result(), planner="b")
    b["collided"] = False  # planner b collides nowhere
    m = metrics_table(pd.concat([a, b], ignore_index=True))
    assert m.planner.tolist() == ["a"] * 4 + ["b"] * 4
    allrows = m[m.clips == "all"].set_index("planner")
    assert allrows.loc["a", "CR"] == 0.25 and allrows.loc["b", "CR"] == 0.0
    # no planner column: one set of rows, no key columns
    m = metrics_table(rollout_table(scene, _result()))
    assert "planner" not in m.columns and m.clips.tolist() == ["all", "safety", "efficiency", "other"]
    # all clips "other": the "other" row would repeat "all", so only "all" is written
    one = rollout_table(scene, _result(), groups={f"c{i}": "other" for i in range(4)})
    assert one.group.tolist() == ["other"] * 4
    assert metrics_table(one).clips.tolist() == ["all"]


def test_write_tables_round_trip(scene, tmp_path):
    df = rollout_table(scene, _result(), planner="hand")
    m = metrics_table(df)
    out = tmp_path / "nested" / "tables"
    write_tables(out, {"rollouts": df, "metrics": m})
    assert sorted(p.name for p in out.iterdir()) == ["metrics.md", "metrics.parquet", "rollouts.md", "rollouts.parquet"]
    pd.testing.assert_frame_equal(pd.read_parquet(out / "rollouts.parquet"), df)
    pd.testing.assert_frame_equal(pd.read_parquet(out / "metrics.parquet"), m)
    md = (out / "metrics.md").read_text().splitlines()
    assert md[0] == "| " + " | ".join(m.columns) + " |" and md[1] == "|" + "|".join(["---"] * len(m.columns)) + "|"
    assert len(md) == 2 + len(m)
    assert md[2].startswith("| hand | all | 4 | 0.250 | 0.250 | 0.500 | 0.250 | 0.988 |")


def test_to_markdown_formats_floats_to_three_places():
    df = pd.DataFrame({"name": ["x", "y"], "n": [1, 2], "v": [0.12345, 2.0]})
    assert to_markdown(df) == "| name | n | v |\n|---|---|---|\n| x | 1 | 0.123 |\n| y | 2 | 2.000 |"
