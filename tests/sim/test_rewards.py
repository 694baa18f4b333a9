import numpy as np

import pytest

from rad2cli.sim.rewards import RewardConfig, combine, critical_step, r_coll, r_eff


def test_r_coll_hand_computed():
    ttc = np.array([[3.0, 3.0, 2.5], [3.0, 0.4, 3.0], [3.0, 3.0, 3.0], [5.0, 4.0, 3.0]])
    np.testing.assert_allclose(r_coll(ttc), [-0.5, -2.6, 0.0, 0.0])


def test_r_coll_collision_and_mask():
    ttc = np.array([[3.0, 2.0, 3.0], [3.0, 1.0, 3.0]])
    collided = np.array([[False, False, True], [False, False, False]])
    mask = np.array([[True, True, True], [True, False, True]])
    np.testing.assert_allclose(r_coll(ttc, mask, 3.0, collided), [-3.0, 0.0])
    assert r_coll(np.zeros((1, 0))).shape == (1,)


def test_critical_step_is_where_r_coll_is_attained():
    ttc = np.array([[3.0, 2.0, 1.0, 1.0], [3.0, 3.0, 3.0, 3.0], [3.0, 2.5, 0.5, 2.0], [3.0, 1.0, 0.2, 3.0]])
    collided = np.array([[False, False, False, False]] * 3 + [[False, False, False, True]])
    mask = np.array([[True] * 4, [True] * 4, [True, True, False, True], [True] * 4])
    # ties: the first step; no TTC under T_max: −1; a masked step is skipped; a collision counts as 0
    np.testing.assert_array_equal(critical_step(ttc, mask, 3.0, collided), [2, -1, 3, 3])
    rc = r_coll(ttc, mask, 3.0, collided)
    crit = critical_step(ttc, mask, 3.0, collided)
    t = np.where(collided, 0.0, ttc)
    np.testing.assert_allclose(t[[0, 2, 3], crit[[0, 2, 3]]] - 3.0, rc[[0, 2, 3]])
    assert critical_step(np.zeros((2, 0))).tolist() == [-1, -1]


def test_r_eff_window():
    rho = np.array([1.07, 1.05, 1.10, 1.0, 1.2, 0.0])
    np.testing.assert_allclose(r_eff(rho), [1.0, 1.0, 1.0, 0.95, 0.9, -0.05])


def test_r_eff_is_bounded_by_the_cap():
    np.testing.assert_allclose(r_eff(np.array([2.0, 9.0, -3.0])), [0.1, 0.1, -0.05])
    with pytest.raises(ValueError):
        RewardConfig(rho_low=1.2, rho_high=1.1)


def test_combined_rewards_weights():
    cfg = RewardConfig(w_coll=2.0, w_eff=0.5)
    out = combine(r_coll(np.array([[3.0, 1.0]])), r_eff(np.array([1.0])), cfg)
    np.testing.assert_allclose(out["r_coll"], [-2.0])
    np.testing.assert_allclose(out["r_eff"], [0.95])
    np.testing.assert_allclose(out["total"], [2.0 * -2.0 + 0.5 * 0.95])


def test_mix_by_objective_ranks_safety_clips_by_r_coll_and_efficiency_clips_by_r_eff():
    from rad2cli.sim.rewards import mix_by_objective

    rw = {"r_coll": np.array([-1.0, -0.5, -2.0]), "r_eff": np.array([0.9, 0.2, 1.0])}
    rw["total"] = rw["r_coll"] + rw["r_eff"]
    np.testing.assert_allclose(mix_by_objective(rw, np.array([True, False, True])), rw["total"])
    np.testing.assert_allclose(mix_by_objective(rw, np.array([True, False, True]), "objective"), [-1.0, 0.2, -2.0])
    with pytest.raises(ValueError, match="mix"):
        mix_by_objective(rw, np.ones(3, bool), "max")


def test_an_off_road_step_can_count_as_a_collision_step_in_r_coll():
    """TTC never under T_max (3 s) but the ego is off the road at step 2: r_coll is 0 for
    the paper's reward and −T_max with ``off_road_fails``, attained at step 2; off the road
    at step 0 only (the logged start, outside the step mask) costs nothing."""
    from types import SimpleNamespace

    from rad2cli.sim.rewards import RewardConfig, rollout_rewards, step_margins

    off = np.array([[False, False, True, False], [True, False, False, False]])
    res = SimpleNamespace(ttc=np.full((2, 4), 5.0), t_max_s=3.0, step_mask=np.array([[False, True, True, True]] * 2),
                          step_off_road=off, progress=np.full(2, 10.0), expert_progress=np.full(2, 10.0))
    np.testing.assert_allclose(step_margins(res), 3.0)
    np.testing.assert_allclose(step_margins(res, True), [[3.0, 3.0, 0.0, 3.0], [3.0] * 4])
    paper = rollout_rewards(res)
    fails = rollout_rewards(res, RewardConfig(off_road_fails=True))
    np.testing.assert_allclose(paper["r_coll"], [0.0, 0.0])
    np.testing.assert_allclose(fails["r_coll"], [-3.0, 0.0])
    assert fails["critical_step"].tolist() == [2, -1]
    np.testing.assert_allclose(fails["r_eff"], paper["r_eff"])
