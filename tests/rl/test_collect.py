"""The collection steps and the rule labels' agent sources, against hand-computed answers."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.rl.collect import draw_groups, interval_min_ttc
from rad2cli.rl.scorer import cv_agent_boxes
from rad2cli.sim.types import PlanConfig


def test_draw_groups_balances_objectives_and_numbers_rollouts_by_batch():
    obj = np.array([0, 0, 0, 1, 1])
    g = draw_groups(np.random.default_rng(0), obj, 3, 2, batch=5)
    assert len(g.rows) == 3 and (obj[g.rows] == [0, 0, 1]).all()  # the first objective takes the remainder
    np.testing.assert_array_equal(g.scene_idx, np.repeat(g.rows, 2))
    np.testing.assert_array_equal(g.rollout_idx, [10, 11, 10, 11, 10, 11])
    np.testing.assert_array_equal(g.group, [0, 0, 1, 1, 2, 2])


def test_interval_min_ttc_reads_the_states_the_decision_drives_to():
    ttc = np.array([[0.1, 2.0, 1.0, 0.5, np.nan], [3.0, 3.0, 3.0, 3.0, 3.0]])
    got = interval_min_ttc(ttc, 3.0, np.array([0, 0, 1]), np.array([0, 3, 2]), h_reuse=2)
    # decision at step 0 drives steps 1–2 (its own step's 0.1 is the previous decision's);
    # at step 3: step 4 (NaN, read as T_max) and past the record's end; env 1: all 3.0
    np.testing.assert_allclose(got, [1.0, 3.0, 3.0])


def test_relative_filtering_scales_the_threshold_by_each_objectives_spread():
    from types import SimpleNamespace

    from rad2cli.rl.collect import filter_thresholds

    r = np.array([-3.0, -1.0, 0.0, 0.0, 0.95, 1.0, 0.90, 0.90])  # safety spread 1.3; efficiency 0.04
    safety = np.array([True] * 4 + [False] * 4)
    cfg = SimpleNamespace(filter=True, filter_rel=0.5, filter_std=0.02)
    got = filter_thresholds(r, safety, cfg)
    np.testing.assert_allclose(got, [0.5 * np.std(r[:4])] * 4 + [0.5 * np.std(r[4:])] * 4)
    assert filter_thresholds(r, safety, SimpleNamespace(filter=True, filter_rel=None, filter_std=0.02)) == 0.02
    assert filter_thresholds(r, safety, SimpleNamespace(filter=False, filter_rel=0.5, filter_std=0.02)) == 0.0


def test_efficiency_collisions_can_be_penalised():
    from rad2cli.sim.rewards import mix_by_objective

    rw = {"r_coll": np.array([-2.0, -2.0, 0.0]), "r_eff": np.array([0.8, 0.8, 1.0]), "total": np.zeros(3)}
    safety, hit = np.array([True, False, False]), np.array([True, True, False])
    np.testing.assert_allclose(mix_by_objective(rw, safety, "objective", hit), [-2.0, 0.8, 1.0])  # unpenalised
    np.testing.assert_allclose(mix_by_objective(rw, safety, "objective", hit, 1.5), [-2.0, -0.7, 1.0])


def test_with_off_road_fail_leaving_the_road_fails_both_objectives_rewards():
    """Two clips × two rollouts, TTC never under T_max = 3 s, ρ = 1 (r_eff 0.95); rollout 1
    (safety) and rollout 3 (efficiency) leave the road. Ignoring the road every reward is
    its objective's best; with ``off_road`` "fail" rollout 1's r_coll is −3 and rollout 3
    pays the efficiency collision penalty (1): 0.95 − 1."""
    from types import SimpleNamespace

    from rad2cli.rl.collect import Groups, score_groups
    from rad2cli.rl.config import RLConfig

    off = np.array([[False, False, False], [False, True, False], [False, False, False], [False, False, True]])
    res = SimpleNamespace(ttc=np.full((4, 3), 5.0), t_max_s=3.0, step_mask=np.array([[False, True, True]] * 4),
                          step_off_road=off, off_road=off.any(1), collided=np.zeros(4, bool),
                          progress=np.full(4, 10.0), expert_progress=np.full(4, 10.0))
    groups = Groups(np.array([0, 1]), np.array([0, 0, 1, 1]), np.arange(4), np.array([0, 0, 1, 1]))
    safety = np.array([True, True, False, False])
    for road, want in (("ignore", [0.0, 0.0, 0.95, 0.95]), ("fail", [0.0, -3.0, 0.95, -0.05])):
        rw, ga, keep = score_groups(res, groups, safety, RLConfig(off_road=road, eff_collision_penalty=1.0))
        np.testing.assert_allclose(rw["total"], want, atol=1e-12)
        assert keep.tolist() == ([False] * 4 if road == "ignore" else [True] * 4)  # no spread: filtered


def test_cv_agent_boxes_extrapolate_the_observed_agents_at_constant_velocity():
    plan = PlanConfig()
    Tp, dt = plan.num_waypoints, plan.waypoint_dt_s
    feats = np.zeros((1, 2, 3, 8), np.float32)
    # agent 0 now (last history index): 10 m ahead, heading +90° relative, ego-frame velocity (0, 2), 4 x 2 m
    feats[0, 0, -1] = [10.0, 0.0, 0.0, 1.0, 0.0, 2.0, 4.0, 2.0]
    mask = np.zeros((1, 2, 3), bool)
    mask[0, 0, -1] = True
    pose = np.array([[100.0, 50.0, np.pi / 2]])  # the ego faces world +y
    box, valid = cv_agent_boxes(feats, mask, pose, plan)
    assert box.shape == (1, 2, Tp, 5) and valid[0, 0].all() and not valid[0, 1].any()
    t = dt * np.arange(1, Tp + 1)
    # ego frame (10, 2t) → world (100 − 2t, 60); heading π/2 + π/2 = π
    np.testing.assert_allclose(box[0, 0, :, 0], 100.0 - 2.0 * t, atol=1e-9)
    np.testing.assert_allclose(box[0, 0, :, 1], 60.0, atol=1e-9)
    np.testing.assert_allclose(box[0, 0, :, 2], np.pi)
    np.testing.assert_allclose(box[0, 0, :, 3:], [[4.0, 2.0]] * Tp)


def test_cv_and_logged_labels_agree_where_the_log_is_constant_velocity(clip_factory):
    """On a clip whose agents drive at constant velocity the two label sources are the same
    rule on the same boxes (up to the observation's float32 rounding)."""
    from rad2cli.rl.scorer import decision_labels
    from rad2cli.sim.env import EnvConfig
    from rad2cli.sim.scene import pack_scenes

    scene = pack_scenes([clip_factory("cv", lead_gap=12.0, lead_speed=5.0)])
    cfg = EnvConfig()
    D = 3
    tp = cfg.plan.num_waypoints
    t = np.arange(1, tp + 1) * cfg.plan.waypoint_dt_s
    speeds = np.array([2.0, 10.0, 20.0])  # slow: behind the lead; fast: into it
    cand = np.stack([np.stack([v * t, np.zeros(tp)], -1) for v in speeds])[None].repeat(D, 0).astype(np.float32)
    step = np.array([10, 20, 30])
    data = {"scene_idx": np.zeros(D, np.int64), "step": step, "pose": scene.ego_log[0, step], "candidates": cand}
    log = decision_labels(scene, data, cfg.plan, cfg.obs, "log")
    cv = decision_labels(scene, data, cfg.plan, cfg.obs, "cv")
    np.testing.assert_allclose(cv, log, atol=1e-6)
    assert log[0, 2] == 0 and log[0, 0] > 0  # at the first decision the fast plan hits the lead, the slow one not
    with pytest.raises(KeyError):
        decision_labels(scene, {"scene_idx": data["scene_idx"]}, cfg.plan, cfg.obs, "cv")


def test_the_buffer_reads_ogo_s_trigger_from_the_front_ttc_when_recorded():
    """A follower closing in (all-agent TTC 0.5 s, front TTC 3 s) gives no compression signal."""
    from types import SimpleNamespace

    from rad2cli.rl.advantages import group_advantages
    from rad2cli.rl.collect import Groups, decision_batch

    D, M, Tp = 2, 3, 8
    from rad2cli.sim.decisions import DecisionLog

    log = DecisionLog(env=np.array([0, 1]), scene_idx=np.array([0, 0]), rollout=np.array([0, 1]),
                      step=np.array([0, 0]), pose=np.zeros((D, 3)), motion=np.zeros((D, 3)),
                      candidates=np.zeros((D, M, Tp, 2)), scores=np.ones((D, M)), chosen=np.zeros(D, np.int64),
                      prob=np.ones(D) / M, chosen_score=np.ones(D), early=np.zeros(D, bool))
    ttc = np.full((2, 5), 0.5)
    front = np.full((2, 5), 3.0)
    groups = Groups(np.array([0]), np.array([0, 0]), np.array([0, 1]), np.array([0, 0]))
    ga = group_advantages(np.array([0.0, 1.0]), groups.group)
    for rec_front, want in ((front, 3.0), (None, 0.5)):
        res = SimpleNamespace(decision_log=log, ttc=ttc, ttc_front=rec_front, t_max_s=3.0)
        b = decision_batch(res, ga.advantages[log.env], np.ones(2, bool), groups, np.array([0]), 0, h_reuse=2)
        np.testing.assert_allclose(b["min_ttc"], [want, want])
        np.testing.assert_allclose(b["weight"], [0.5, 0.5])
        np.testing.assert_allclose(b["advantage"], [-1.0, 1.0])
