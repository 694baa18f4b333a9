"""The compiled pose lookup along the agents' logged paths (IDM agents), by hand and
against its numpy definition."""

from __future__ import annotations

import numpy as np

from rad2cli.sim.idm_kernel import at_arc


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


def test_pose_at_arc_by_hand():
    """A path along +x with a stop (arc length 0, 1, 1, 3): the pose interpolates in arc
    length; an arc on the stop gets the stop's end pose; past the end, the last pose; the
    yaw interpolates the short way across ±π."""
    s_log = np.array([[[0.0, 1.0, 1.0, 3.0], [0.0, 2.0, 2.0, 2.0]]])
    pose = np.zeros((1, 2, 4, 3))
    pose[0, 0, :, 0] = [0.0, 1.0, 1.0, 3.0]
    pose[0, 0, :, 2] = [0.0, 0.2, 0.4, 0.6]
    pose[0, 1, :, 1] = [0.0, 2.0, 2.0, 2.0]
    pose[0, 1, :, 2] = [3.0, -3.0, -3.0, -3.0]
    arc = np.array([[[0.5, 1.0, 2.0, 5.0], [1.0, 0.0, 2.0, 9.0]]])
    xy, yaw = at_arc(s_log, s_log.max(axis=(1, 2)), pose, np.array([0]), arc)
    np.testing.assert_allclose(xy[0, 0, :, 0], [0.5, 1.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(yaw[0, 0], [0.1, 0.4, 0.5, 0.6], atol=1e-12)
    np.testing.assert_allclose(xy[0, 1, :, 1], [1.0, 0.0, 2.0, 2.0], atol=1e-12)
    half = 3.0 + 0.5 * (2 * np.pi - 6.0)  # 3 → −3 is +0.283 rad across π, not −6
    np.testing.assert_allclose(yaw[0, 1], [half, 3.0, -3.0, -3.0], atol=1e-12)
