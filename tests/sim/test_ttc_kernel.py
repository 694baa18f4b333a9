"""The compiled TTC pieces by hand: the logged agents' future boxes and the first-overlap
search (any agent, and the subset's agents)."""

from __future__ import annotations

import numpy as np

from rad2cli.sim.ttc_kernel import first_overlaps, log_future


def test_log_future_gathers_boxes_at_the_steps():
    rng = np.random.default_rng(0)
    S, N, T = 2, 3, 6
    pose = rng.normal(size=(S, N, T, 3))
    size = rng.uniform(1, 5, (S, N, 2))
    valid = rng.random((S, N, T)) < 0.7
    s = np.array([1, 0])
    steps = np.array([[2, 3, 4], [5, 5, 5]])
    in_clip = np.array([[True, True, False], [True, False, False]])
    boxes, ok = log_future(pose, size, valid, s, steps, in_clip)
    assert boxes.shape == (2, N, 3, 5) and ok.shape == (2, N, 3)
    for r in range(2):
        for k in range(3):
            np.testing.assert_array_equal(boxes[r, :, k, :3], pose[s[r], :, steps[r, k]])
            np.testing.assert_array_equal(boxes[r, :, k, 3:], size[s[r]])
            np.testing.assert_array_equal(ok[r, :, k], valid[s[r], :, steps[r, k]] & in_clip[r, k])


def _case():
    """Ego 4 × 2 m moving +1 m a step from x = 0 (L = 5 steps); agents 4 × 2 m: 0 parked at
    x = 10 (never reached), 1 coming at 1 m a step from x = 9 (touches at step 3: ego front
    k + 2 ≥ its back 7 − k), 2 parked at x = 5 (touches at step 1: k + 2 ≥ 3). Agents' futures
    run two steps longer than the look-ahead."""
    L, Lf = 5, 7
    k = np.arange(L, dtype=float)
    ego = np.stack([k, 0 * k, 0 * k, 4 + 0 * k, 2 + 0 * k], -1)[None]
    kf = np.arange(Lf, dtype=float)
    xs = np.stack([np.full(Lf, 10.0), 9.0 - kf, np.full(Lf, 5.0)])
    fut = np.stack([xs, 0 * xs, 0 * xs, 4 + 0 * xs, 2 + 0 * xs], -1)[None]
    return ego, fut, np.ones((1, 3, Lf), bool)


def test_first_overlap_by_hand():
    ego, fut, valid = _case()
    sub = np.array([[True, True, False]])
    first, first_sub = first_overlaps(ego, fut, valid, 20.0, sub, True)
    assert first.tolist() == [1] and first_sub.tolist() == [3]  # any: the parked car; subset: the oncoming
    first, first_sub = first_overlaps(ego, fut, valid, 20.0, sub, False)
    assert first.tolist() == [1] and first_sub.tolist() == [5]  # no subset asked: L
    valid[0, 2] = False  # the parked car not observed: the oncoming one is the first
    assert first_overlaps(ego, fut, valid, 20.0, sub, True)[0].tolist() == [3]
    valid[0, 1, 3] = False  # nor the oncoming one at step 3: step 4
    assert first_overlaps(ego, fut, valid, 20.0, sub, True)[0].tolist() == [4]
    # the near filter: centres farther apart than ``reach`` in x or y are not tested
    ego, fut, valid = _case()
    assert first_overlaps(ego, fut, valid, 4.0, sub, True)[0].tolist() == [1]  # the parked car is 4 m off at step 1
    assert first_overlaps(ego, fut, valid, 3.0, sub, True)[0].tolist() == [2]  # ... 3 m at step 2
    assert first_overlaps(ego, fut, valid, 2.5, sub, True)[0].tolist() == [3]  # ... 2 m at step 3
    assert first_overlaps(ego, fut, valid, 0.5, sub, True)[0].tolist() == [5]
