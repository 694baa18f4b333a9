import numpy as np

from rad2cli.rl.credit import credit_window


def test_each_rollout_is_credited_before_its_own_critical_step_and_a_safe_one_over_its_groups():
    # two groups of two rollouts, decisions every 4 steps (H_reuse 4) over steps 0..19
    steps = np.arange(0, 20, 4)
    env = np.repeat(np.arange(5), len(steps))
    step = np.tile(steps, 5)
    group = np.array([0, 0, 0, 1, 1])
    # group 0: critical at 13 and 9, the third rollout never under T_max -> its group's [9 - 4, 13];
    # group 1: one rollout never under T_max, the other critical at step 2 -> [2 - 4, 2] for both
    critical = np.array([13, 9, -1, -1, 2])
    got = credit_window(env, step, group, critical, np.ones(5, bool), h_reuse=4, before_steps=4)
    # a decision at s covers [s, s + 4): credited where that overlaps the window
    want = np.array([
        [False, False, True, True, False],  # [9, 13]: 0-3 and 4-7 end before 9; 16 starts after 13
        [False, True, True, False, False],  # [5, 9]
        [False, True, True, True, False],   # [5, 13]
        [True, False, False, False, False],  # [-2, 2]
        [True, False, False, False, False],
    ])
    np.testing.assert_array_equal(got.reshape(5, -1), want)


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
