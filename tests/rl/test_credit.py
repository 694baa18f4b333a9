"""Credit per latched interval (rad2cli.rl.credit), against hand-computed values."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rad2cli.rl.credit import (chosen_label_z, interval_margins, label_signal_metrics, oracle_advantages,
                               step_advantages, step_rewards, to_go_margins)

# Two rollouts of one clip, T = 6 steps, T_max = 3: rollout 0 comes within 1 s at step 2
# and is clear afterwards; rollout 1 is clear until 0.5 s at step 5.
MARGIN = np.array([[3.0, 3.0, 1.0, 3.0, 3.0, 3.0],
                   [3.0, 3.0, 3.0, 3.0, 3.0, 0.5]])


def test_interval_margins_read_the_steps_after_the_decision():
    got = interval_margins(MARGIN, h_reuse=2)
    # step t covers t+1, t+2 (the last step repeats past the end)
    np.testing.assert_array_equal(got[0], [1.0, 1.0, 3.0, 3.0, 3.0, 3.0])
    np.testing.assert_array_equal(got[1], [3.0, 3.0, 3.0, 0.5, 0.5, 0.5])


def test_to_go_is_the_bottleneck_after_the_decision():
    got = to_go_margins(MARGIN, t_max_s=3.0)
    np.testing.assert_array_equal(got[0], [1.0, 1.0, 3.0, 3.0, 3.0, 3.0])
    np.testing.assert_array_equal(got[1], [0.5, 0.5, 0.5, 0.5, 0.5, 3.0])
    # the first decision's reward-to-go is the paper's r_coll (steps after the start)
    np.testing.assert_array_equal(got[:, 0], MARGIN[:, 1:].min(1))


def test_step_rewards_replace_only_the_weighted_r_coll_share():
    r_coll = MARGIN[:, 1:].min(1) - 3.0          # [-2, -2.5]
    total = np.array([-2.0, 0.7])                # rollout 1: an efficiency clip (its r_eff)
    got = step_rewards("to_go", MARGIN, 3.0, 2, total, r_coll, coll_weight=np.array([1.0, 0.0]))
    np.testing.assert_allclose(got[0], [-2.0, -2.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(got[1], np.full(6, 0.7))
    with pytest.raises(ValueError, match="credit"):
        step_rewards("rollout", MARGIN, 3.0, 2, total, r_coll, np.ones(2))


def test_decision_advantages_standardise_within_the_group_at_the_same_step():
    # group 0 = envs 0, 1; group 1 = env 2 alone (no ranking: 0)
    R = np.array([[-2.0, 0.0, 0.0],
                  [-1.0, -1.0, 0.0],
                  [-3.0, -3.0, -3.0]])
    adv = step_advantages(R, np.array([0, 0, 1]), env=np.array([0, 1, 0, 1, 0, 2]),
                              step=np.array([0, 0, 1, 1, 2, 0]))
    # step 0: (-2, -1) → mean -1.5, std 0.5 → -1, +1; step 1: (0, -1) → +1, -1; step 2 agree → 0
    np.testing.assert_allclose(adv, [-1.0, 1.0, 1.0, -1.0, 0.0, 0.0])


def test_rollout_credit_is_the_paper_advantage_and_interval_credit_spares_later_decisions():
    """collect.decision_advantages end to end on a two-rollout safety group."""
    from rad2cli.rl.advantages import group_advantages
    from rad2cli.rl.collect import Groups, decision_advantages as collect_adv
    from rad2cli.rl.config import RLConfig

    log = SimpleNamespace(env=np.array([0, 0, 0, 1, 1, 1]), step=np.array([0, 2, 4, 0, 2, 4]))
    res = SimpleNamespace(decision_log=log, ttc=MARGIN.copy(), step_mask=np.ones_like(MARGIN, bool), t_max_s=3.0)
    rw = {"r_coll": MARGIN[:, 1:].min(1) - 3.0, "total": MARGIN[:, 1:].min(1) - 3.0}
    groups = Groups(np.array([0]), np.array([0, 0]), np.array([0, 1]), np.array([0, 0]))
    ga = group_advantages(rw["total"], groups.group)
    safety = np.ones(2, bool)
    paper = collect_adv(res, rw, ga, groups, safety, RLConfig())
    np.testing.assert_allclose(paper, [1, 1, 1, -1, -1, -1])     # r_coll -2 vs -2.5
    itv = collect_adv(res, rw, ga, groups, safety, RLConfig(credit="interval", h_reuse=2))
    # step 0: (1 vs 3) → rollout 0 worse; step 2: (3 vs 3) tie → 0; step 4: (3 vs 0.5) → rollout 1 worse
    np.testing.assert_allclose(itv, [-1, 0, 1, 1, 0, -1])
    togo = collect_adv(res, rw, ga, groups, safety, RLConfig(credit="to_go", h_reuse=2))
    # step 0: (1 vs 0.5); steps 2, 4: (3 vs 0.5)
    np.testing.assert_allclose(togo, [1, 1, 1, -1, -1, -1])


def test_an_unknown_credit_is_refused():
    from rad2cli.errors import Rad2InputError
    from rad2cli.rl.config import RLConfig

    with pytest.raises(Rad2InputError, match="credit"):
        RLConfig(credit="window")


def test_chosen_label_z_rates_the_choice_among_its_candidates():
    labels = np.array([[1.0, 0.0, 0.5, 0.5],     # mean 0.5, std sqrt(1/8)
                       [0.3, 0.3, 0.3, 0.3]])    # all agree: no verdict
    got = chosen_label_z(labels, np.array([0, 2]))
    np.testing.assert_allclose(got, [0.5 / np.sqrt(1 / 8), 0.0])
    np.testing.assert_allclose(chosen_label_z(labels, None), [0.5 / np.sqrt(1 / 8), 0.0])  # the best label
    np.testing.assert_allclose(chosen_label_z(labels, np.array([1, 0]), standardise=False), [-0.5, 0.0])
    np.testing.assert_allclose(oracle_advantages("oracle_gap", labels, np.array([0, 2])), [0.5, 0.0])
    np.testing.assert_allclose(oracle_advantages("oracle", labels, np.array([0, 2])), got)
    with pytest.raises(ValueError, match="credit"):
        oracle_advantages("rollout", labels, np.array([0, 2]))
    assert chosen_label_z(np.zeros((0, 4)), np.zeros(0, np.int64)).shape == (0,)


def test_label_signal_metrics_correlate_advantages_with_the_verdict_by_objective():
    adv = np.array([1.0, -1.0, 2.0, 0.0, 0.5, 0.5])
    z = np.array([2.0, -2.0, 1.0, 3.0, 1.0, -1.0])
    obj = np.array([0, 0, 1, 1, 1, 1])
    got = label_signal_metrics(adv, z, obj, best_z=np.full(6, 2.5))
    assert got["adv/label_corr/safety"] == pytest.approx(1.0)   # two points on a rising line
    # efficiency: a = (2, 0, .5, .5), z = (1, 3, 1, -1): centred (1.25, -.75, -.25, -.25), (0, 2, 0, -2);
    # covariance sum -1.5 + 0.5 = -1, squares 2.25 and 8
    assert got["adv/label_corr/efficiency"] == pytest.approx(-1 / np.sqrt(2.25 * 8))
    assert got["adv/label_corr"] == pytest.approx(np.corrcoef(adv, z)[0, 1])
    assert got["adv/chosen_label_z"] == pytest.approx(4 / 6) and got["adv/best_label_z"] == 2.5
    # a constant side has no correlation: left out, not NaN
    assert "adv/label_corr/safety" not in label_signal_metrics(np.zeros(6), z, obj)
