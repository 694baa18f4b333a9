"""The compiled agent-history features, by hand: ego-frame positions, headings and
velocities of the chosen agents over the history window, and its mask."""

from __future__ import annotations

import numpy as np

from rad2cli.sim.observation_kernel import agent_history
from rad2cli.sim.types import AGENT_FEATURES


def _agents():
    """One clip, T = 5: agent 0 at (10, 5) heading +y at 3 m/s, 4 × 2 m; agent 1 at
    (10 − t, 0) heading −x at 1 m/s, 1 × 0.5 m, unobserved at t = 3."""
    T = 5
    t = np.arange(T, dtype=float)
    pose = np.zeros((1, 2, T, 3))
    pose[0, 0] = np.stack([np.full(T, 10.0), np.full(T, 5.0), np.full(T, np.pi / 2)], -1)
    pose[0, 1] = np.stack([10.0 - t, np.zeros(T), np.full(T, np.pi)], -1)
    vel = np.zeros((1, 2, T, 2))
    vel[0, 0, :, 1] = 3.0
    vel[0, 1, :, 0] = -1.0
    valid = np.ones((1, 2, T), bool)
    valid[0, 1, 3] = False
    size = np.array([[[4.0, 2.0], [1.0, 0.5]]])
    return pose, vel, valid, size


def test_history_features_by_hand():
    """Seen from the ego at (10, 0) heading +y: agent 0 is 5 m ahead, aligned, at 3 m/s
    forward; agent 1 at step h is h m to the left, turned +90°, moving left at 1 m/s."""
    assert AGENT_FEATURES == ("x", "y", "cos_yaw", "sin_yaw", "vx", "vy", "length", "width")
    pose, vel, valid, size = _agents()
    ego = np.array([[10.0, 0.0, np.pi / 2]])
    feats, mask = agent_history(pose, vel, valid, size, np.array([0]), np.array([[1, 0]]), np.array([[True, True]]),
                                np.array([4]), ego, 3)
    assert feats.shape == (1, 2, 3, 8) and mask.shape == (1, 2, 3)
    assert mask[0].tolist() == [[True, False, True], [True, True, True]]  # history steps 2, 3, 4
    np.testing.assert_allclose(feats[0, 1], [[5.0, 0.0, 1.0, 0.0, 3.0, 0.0, 4.0, 2.0]] * 3, atol=1e-12)
    for k, h in ((0, 2), (2, 4)):
        np.testing.assert_allclose(feats[0, 0, k], [0.0, h, 0.0, 1.0, 0.0, 1.0, 1.0, 0.5], atol=1e-12)
    assert not feats[0, 0, 1].any()  # unobserved: zero features


def test_history_before_the_clip_and_absent_agents_are_masked():
    pose, vel, valid, size = _agents()
    ego = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    feats, mask = agent_history(pose, vel, valid, size, np.array([0, 0]), np.array([[0, 1], [0, 1]]),
                                np.array([[True, True], [True, False]]), np.array([1, 4]), ego, 4)
    # step 1, 4 steps of history: steps −2, −1 are before the clip
    assert mask[0].tolist() == [[False, False, True, True], [False, False, True, True]]
    assert not feats[0, :, :2].any()
    np.testing.assert_allclose(feats[0, 0, 3, :2], [10.0, 5.0])  # the world frame, as the ego sits at the origin
    assert not mask[1, 1].any() and not feats[1, 1].any()  # not present: nothing observed
