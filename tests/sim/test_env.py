"""The batched environment and the baseline planners on hand-built clips with known outcomes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.sim.env import BEVWarpEnv, EnvConfig
from rad2cli.sim.planners import make_planner
from rad2cli.sim.results import metrics_table, rollout_table
from rad2cli.sim.rollout import run_closed_loop
from rad2cli.sim.scene import pack_scenes


def _rear_ender(straight_clip, steps=81):
    """Ego at 5 m/s; a car 12 m behind at 15 m/s runs into it (the ego is not at fault)."""
    c = straight_clip("rear", steps=steps, speed=5.0, lead_gap=60, lead_speed=5.0)
    t = np.arange(steps) * 0.1
    x = c.x.copy()
    vx = c.vx.copy()
    x[1] = -12.0 + 15.0 * t
    vx[1] = 15.0
    return replace(c, x=x, vx=vx)


@pytest.fixture
def scene(clip_factory):
    straight_clip = clip_factory
    clips = [
        straight_clip("free", lead_gap=60, lead_speed=10.0),  # lead pulls along: nothing happens
        straight_clip("stopped", lead_gap=45, lead_speed=0.0),  # a stopped car ahead (the log drives through it)
        _rear_ender(straight_clip),
    ]
    return pack_scenes(clips)


def test_latched_execution_counts_decisions(scene):
    for h in (1, 4, 8):
        res, _ = run_closed_loop(scene, make_planner("log_replay"), EnvConfig(h_reuse=h), scene_idx=[0])
        assert res.steps[0] == 80
        assert res.decisions[0] == int(np.ceil(80 / h))


def test_log_replay_tracks_the_expert(scene):
    res, _ = run_closed_loop(scene, make_planner("log_replay"), EnvConfig(), scene_idx=[0])
    assert not res.collided[0] and not res.off_road[0]
    assert res.expert_progress[0] == pytest.approx(80.0, abs=0.1)  # 10 m/s for 8 s
    assert res.progress[0] == pytest.approx(res.expert_progress[0], rel=0.02)
    assert res.min_ttc[0] == 3.0


def test_constant_velocity_hits_a_stopped_car_at_fault(scene):
    res, _ = run_closed_loop(scene, make_planner("constant_velocity"), EnvConfig(), scene_idx=[1])
    # gap to the stopped car's rear: 45 - 4.5 = 40.5 m at 10 m/s -> contact after ~4.05 s
    assert res.collided[0] and res.at_fault[0]
    assert 38 <= res.collision_step[0] <= 42
    assert res.steps[0] == res.collision_step[0]  # the rollout ends at the collision
    assert res.min_ttc[0] == 0.0
    ttc = res.ttc[0]
    # TTC counts down as the ego closes at 10 m/s: 3 s horizon reached ~3 s before contact
    k = res.collision_step[0]
    assert np.nanmin(ttc[: k - 31]) == 3.0 and ttc[k - 10] == pytest.approx(1.0, abs=0.15)


def test_hit_from_behind_is_not_at_fault(scene):
    res, _ = run_closed_loop(scene, make_planner("constant_velocity"), EnvConfig(), scene_idx=[2])
    assert res.collided[0] and not res.at_fault[0]


def test_pdm_stops_for_the_stopped_car(scene):
    res, _ = run_closed_loop(scene, make_planner("pdm"), EnvConfig(), scene_idx=[1])
    assert not res.collided[0]
    assert res.progress[0] < 41.0


def test_off_road_is_detected(scene):
    env = BEVWarpEnv(scene, [0], EnvConfig(h_reuse=40))
    t = 0.5 * np.arange(1, 9)
    traj = np.stack([10 * t, 2.0 * t**2], -1)[None]  # swerve left off the 2-lane road (y > 5.25 m)
    env.commit(env.plan_indices(), traj)
    for _ in range(39):
        env.advance()
    assert env.off_road[0]


def test_bad_trajectories_are_refused(scene):
    env = BEVWarpEnv(scene, [0, 1], EnvConfig())
    idx = env.plan_indices()
    with pytest.raises(ValueError, match="shape"):
        env.commit(idx, np.zeros((2, 3, 2)))
    bad = np.zeros((2, 8, 2))
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.commit(idx, bad)
    with pytest.raises(RuntimeError, match="need a trajectory"):
        env.advance()
    with pytest.raises(Rad2InputError, match="unknown planner"):
        make_planner("teleport")


def test_results_tables(scene):
    res, traces = run_closed_loop(scene, make_planner("constant_velocity"), EnvConfig(), trace_envs=[1])
    df = rollout_table(scene, res, planner="cv")
    assert list(df.collided) == [False, True, True] and list(df.at_fault) == [False, True, False]
    m = metrics_table(df)
    row = m[m.clips == "all"].iloc[0]
    assert row["CR"] == pytest.approx(2 / 3) and row["AF-CR"] == pytest.approx(1 / 3)
    assert row["Safety@1"] == pytest.approx(1 / 3)
    # r_coll = min_t(T_t - T_max): -3 for the collided rollouts, 0 for the free one
    assert list(df.r_coll) == [0.0, -3.0, -3.0]
    (tr,) = traces
    assert tr.clip_id == "stopped" and tr.bev_warped is not None and tr.bev_warped.shape[1:] == (8, 128, 128)
    assert tr.events[0][1].startswith("collision (at fault)")
    # BEV frames every h_reuse steps up to and including the collision step, none repeated
    assert tr.bev_mask.sum() == len(tr.bev_warped) == len(range(0, res.steps[1] + 1, EnvConfig().h_reuse))


def test_env_idx_is_a_read_only_alias_of_scene_idx():
    from rad2cli.data.sources.synthetic import generate
    from rad2cli.sim.env import BEVWarpEnv
    from rad2cli.sim.scene import pack_scenes

    env = BEVWarpEnv(pack_scenes(list(generate(2, seed=1))), [1, 0, 1])
    np.testing.assert_array_equal(env.scene_idx, [1, 0, 1])
    assert env.idx is env.scene_idx
    with pytest.raises(AttributeError):
        env.idx = np.zeros(3, np.int64)
