import numpy as np

import pytest

from rad2cli.sim.rewards import RewardConfig, combine, r_coll, r_eff


def test_r_coll_hand_computed():
    ttc = np.array([[3.0, 3.0, 2.5], [3.0, 0.4, 3.0], [3.0, 3.0, 3.0], [5.0, 4.0, 3.0]])
    np.testing.assert_allclose(r_coll(ttc), [-0.5, -2.6, 0.0, 0.0])


def test_r_coll_collision_and_mask():
    ttc = np.array([[3.0, 2.0, 3.0], [3.0, 1.0, 3.0]])
    collided = np.array([[False, False, True], [False, False, False]])
    mask = np.array([[True, True, True], [True, False, True]])
    np.testing.assert_allclose(r_coll(ttc, mask, 3.0, collided), [-3.0, 0.0])
    assert r_coll(np.zeros((1, 0))).shape == (1,)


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
