"""rad2cli.rl.scorer against hand-computed answers."""

from __future__ import annotations


import numpy as np



def test_rule_scores_of_plans_behind_a_lead_at_the_experts_pace_half_of_it_and_into_it(clip_factory):
    """Lead 30 m ahead at the ego's 10 m/s: the expert's pace scores 1; half of it 0.6·0.5 +
    0.4 = 0.7; 20 m/s reaches the lead's box at t = 3 s → 0; 15 m/s never touches it but
    its box pushed 1 s ahead does (ttc_ok False) → 0.6."""
    from rad2cli.rl.scorer import rule_scores
    from rad2cli.sim.scene import pack_scenes
    from rad2cli.sim.types import PlanConfig

    plan = PlanConfig()
    scene = pack_scenes([clip_factory("lead", steps=120)])
    t = plan.waypoint_dt_s * np.arange(1, plan.num_waypoints + 1)
    cand = np.stack([np.stack([v * t, np.zeros_like(t)], -1) for v in (10.0, 5.0, 20.0, 15.0)])[None]
    s = rule_scores(scene, np.array([0]), np.array([0]), scene.ego_log[[0], 0], cand, plan)
    np.testing.assert_allclose(s[0], [1.0, 0.7, 0.0, 0.6], atol=1e-9)


def test_with_off_road_fail_a_candidate_leaving_the_road_scores_0(clip_factory):
    """The lead test's expert pace, once straight (score 1) and once drifting to y = −4 m,
    below the road's edge at −1.75 m (no agent there, travel at least the expert's: 1 when
    the road is ignored); with ``off_road`` "fail" the drifting one scores 0."""
    from rad2cli.rl.scorer import rule_scores
    from rad2cli.sim.scene import pack_scenes
    from rad2cli.sim.types import PlanConfig

    plan = PlanConfig()
    scene = pack_scenes([clip_factory("lead", steps=120)])
    t = plan.waypoint_dt_s * np.arange(1, plan.num_waypoints + 1)
    cand = np.stack([np.stack([10.0 * t, np.zeros_like(t)], -1), np.stack([10.0 * t, -4.0 * t / t[-1]], -1)])[None]
    args = (scene, np.array([0]), np.array([0]), scene.ego_log[[0], 0], cand, plan)
    np.testing.assert_allclose(rule_scores(*args)[0], [1.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(rule_scores(*args, off_road="fail")[0], [1.0, 0.0], atol=1e-9)
