import numpy as np

from rad2cli.rl.credit import credit_window


def test_the_window_spans_the_groups_critical_steps_on_the_decision_grid():
    # two groups of two rollouts, decisions every 4 steps (H_reuse 4) over steps 0..19
    steps = np.arange(0, 20, 4)
    env = np.repeat(np.arange(4), len(steps))
    step = np.tile(steps, 4)
    group = np.array([0, 0, 1, 1])
    # group 0: rollouts critical at steps 13 and 9 -> window [9 - 4, 13] = [5, 13];
    # group 1: one rollout never under T_max, the other critical at step 2 -> [2 - 4, 2]
    critical = np.array([13, 9, -1, 2])
    got = credit_window(env, step, group, critical, np.ones(4, bool), h_reuse=4, before_steps=4)
    # a decision at s covers [s, s + 4): credited where that overlaps the window
    want0 = np.array([False, True, True, True, False])  # 0-3 ends before 5; 16 starts after 13
    want1 = np.array([True, False, False, False, False])
    np.testing.assert_array_equal(got.reshape(4, -1), np.stack([want0, want0, want1, want1]))


def test_groups_without_a_critical_step_or_not_ranked_by_r_coll_keep_every_decision():
    env = np.repeat(np.arange(4), 3)
    step = np.tile([0, 8, 16], 4)
    group = np.array([0, 0, 1, 1])
    critical = np.array([-1, -1, 3, 3])
    applies = np.array([True, True, False, False])  # group 1: efficiency clips (r_eff)
    assert credit_window(env, step, group, critical, applies, h_reuse=8, before_steps=0).all()


def test_a_zero_window_credits_only_the_decisions_latched_over_the_critical_steps():
    env = np.zeros(4, np.int64)
    step = np.array([0, 8, 16, 24])
    got = credit_window(env, step, np.zeros(1), np.array([17]), np.ones(1, bool), h_reuse=8, before_steps=0)
    np.testing.assert_array_equal(got, [False, False, True, False])
