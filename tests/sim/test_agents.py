"""Logged agents: the look-ahead boxes the TTC and the replanning trigger read."""

from __future__ import annotations

import numpy as np

from rad2cli.sim.agents import LogAgents
from rad2cli.sim.scene import pack_scenes


def test_log_agents_future_reads_the_log_clamped_at_its_end(clip_factory):
    """Boxes (R, N, L, 5) = logged pose and size at t..t+L-1; past a clip's last step the
    last pose repeats and validity is False; the same numbers from a non-contiguous scene
    as from the packed (contiguous) one."""
    scene = pack_scenes([clip_factory("a"), clip_factory("b")])
    rows = np.array([0, 1, 1])
    agents = LogAgents(scene, np.array([0, 1, 1]))
    t = np.array([0, 3, scene.num_steps[1] - 2])
    L = 5
    boxes, valid = agents.future(np.arange(3), t, L)
    N, T = scene.agent_pose.shape[1:3]
    assert boxes.shape == (3, N, L, 5) and valid.shape == (3, N, L) and N > 0 and valid[:2].any()
    for r, (s, t0) in enumerate(zip(rows, t)):
        for k in range(L):
            step = min(t0 + k, T - 1)
            np.testing.assert_array_equal(boxes[r, :, k, :3], scene.agent_pose[s, :, step])
            np.testing.assert_array_equal(boxes[r, :, k, 3:], scene.agent_size[s])
            in_clip = t0 + k <= scene.num_steps[s] - 1
            np.testing.assert_array_equal(valid[r, :, k], scene.agent_valid[s, :, step] & in_clip)
    assert not valid[2, :, 2:].any()  # two steps past the end of clip b
    strided = pack_scenes([clip_factory("a"), clip_factory("b")])
    strided.agent_pose = np.asfortranarray(strided.agent_pose)
    b2, v2 = LogAgents(strided, np.array([0, 1, 1])).future(np.arange(3), t, L)
    assert np.array_equal(b2, boxes) and np.array_equal(v2, valid)


