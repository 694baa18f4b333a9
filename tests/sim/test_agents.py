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


def _at_arc_numpy(s_log, log_pose, rows, arc):
    """Pose at arc lengths along the logged paths, as numpy expressions (one searchsorted over
    the rows made monotonic by per-row offsets): the definition the compiled lookup follows."""
    from rad2cli.geometry import wrap_angle

    sl = s_log[rows]
    R, N, T = sl.shape
    Q = arc.shape[-1]
    flat = sl.reshape(R * N, T)
    off = (np.arange(R * N) * (float(flat.max(initial=0.0)) + 10.0))[:, None]
    q = np.minimum(arc.reshape(R * N, Q), flat[:, -1:])
    j = np.searchsorted((flat + off).ravel(), (q + off).ravel(), side="right").reshape(R * N, Q) - 1
    j = np.clip(j - (np.arange(R * N) * T)[:, None], 0, T - 2)
    s0, s1 = np.take_along_axis(flat, j, 1), np.take_along_axis(flat, j + 1, 1)
    w = np.clip((q - s0) / np.maximum(s1 - s0, 1e-9), 0.0, 1.0)
    lp = log_pose[rows].reshape(R * N, T, 3)
    p0, p1 = np.take_along_axis(lp, j[..., None], 1), np.take_along_axis(lp, (j + 1)[..., None], 1)
    xy = p0[..., :2] * (1 - w[..., None]) + p1[..., :2] * w[..., None]
    yaw = np.where((s1 - s0) > 1e-6, p0[..., 2] + wrap_angle(p1[..., 2] - p0[..., 2]) * w, p0[..., 2])
    return xy.reshape(R, N, Q, 2), yaw.reshape(R, N, Q)


def test_idm_pose_at_arc_equals_the_numpy_definition_bit_for_bit():
    """Paths with stops (flat arc length), arcs on logged steps exactly, between them and past
    the end, rows repeated and out of order: the compiled lookup gives numpy's poses."""
    from rad2cli.sim.idm_kernel import at_arc

    rng = np.random.default_rng(3)
    B, N, T, Q = 7, 5, 40, 9
    step = rng.uniform(0, 2, (B, N, T - 1)) * (rng.random((B, N, T - 1)) > 0.3)  # stops
    s_log = np.concatenate([np.zeros((B, N, 1)), np.cumsum(step, -1)], -1)
    log_pose = np.concatenate([rng.uniform(-50, 50, (B, N, T, 2)), rng.uniform(-4, 4, (B, N, T, 1))], -1)
    rows = np.array([3, 0, 3, 6, 1])
    arc = rng.uniform(0, 1.1, (len(rows), N, Q)) * s_log[rows][..., -1:]
    arc[..., 0] = s_log[rows][..., 7]  # exactly on a logged step (inside a stop, at times)
    xy, yaw = at_arc(s_log, s_log.max(axis=(1, 2), initial=0.0), log_pose, rows, arc)
    want_xy, want_yaw = _at_arc_numpy(s_log, log_pose, rows, arc)
    assert np.array_equal(xy, want_xy) and np.array_equal(yaw, want_yaw)
    assert (arc > s_log[rows][..., -1:]).any()  # past the end: held at the last logged pose
