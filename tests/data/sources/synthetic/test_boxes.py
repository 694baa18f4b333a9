"""Oriented-box overlap (``synthetic/boxes``): known answers, agreement with an independent
separating-axis check on random boxes, the margin of ``ego_overlaps`` and the pairs of
``pair_overlaps``."""

from __future__ import annotations

import numpy as np
from synthetic_geometry import sat_overlap

from rad2cli.data.sources.synthetic.boxes import (
    boxes_overlap,
    ego_overlaps,
    pair_overlaps,
)


def test_sat_helper_known_answers():
    a = np.array([0.0, 0.0, 0.0, 4.0, 2.0])
    assert sat_overlap(a, np.array([3.9, 0.0, 0.0, 4.0, 2.0]))
    assert not sat_overlap(a, np.array([4.1, 0.0, 0.0, 4.0, 2.0]))
    # rotated 45 deg: corner reach is 3*sqrt(2)/2 ~ 2.12 along x from its centre
    assert not sat_overlap(a, np.array([4.2, 0.0, np.pi / 4, 3.0, 3.0]))
    assert sat_overlap(a, np.array([4.0, 0.0, np.pi / 4, 3.0, 3.0]))


def test_boxes_overlap_known_answers():
    # A: 4 x 2 at the origin. B: 4 x 2 beside it along x, touching at 4.0 apart.
    ov = boxes_overlap(0.0, 0.0, 0.0, 4.0, 2.0, np.array([3.9, 4.1, 0.0, 0.0]), np.array([0.0, 0.0, 1.9, 2.1]), 0.0,
                       4.0, 2.0)
    assert ov.tolist() == [True, False, True, False]
    # B a 3 x 3 square turned 45°: its corner reaches 3/sqrt(2) = 2.12 m toward A's face at x = 2.
    assert not boxes_overlap(0.0, 0.0, 0.0, 4.0, 2.0, 4.2, 0.0, np.pi / 4, 3.0, 3.0)
    assert boxes_overlap(0.0, 0.0, 0.0, 4.0, 2.0, 4.0, 0.0, np.pi / 4, 3.0, 3.0)
    # A long thin box turned 90° crosses A though its centre is 3 m away.
    assert boxes_overlap(0.0, 0.0, 0.0, 4.0, 2.0, 0.0, 3.0, np.pi / 2, 8.0, 0.5)
    # Corner to corner along the diagonal: the axis-aligned gaps overlap, a box edge normal separates.
    assert not boxes_overlap(0.0, 0.0, np.pi / 4, 4.0, 0.5, 2.0, -2.0, np.pi / 4, 4.0, 0.5)


def test_boxes_overlap_agrees_with_an_independent_check_on_random_boxes():
    r = np.random.default_rng(0)
    a = np.stack([r.uniform(-3, 3, 2000), r.uniform(-3, 3, 2000), r.uniform(-np.pi, np.pi, 2000),
                  r.uniform(0.5, 5, 2000), r.uniform(0.5, 2.5, 2000)], -1)
    b = np.stack([r.uniform(-3, 3, 2000), r.uniform(-3, 3, 2000), r.uniform(-np.pi, np.pi, 2000),
                  r.uniform(0.5, 5, 2000), r.uniform(0.5, 2.5, 2000)], -1)
    got = boxes_overlap(*a.T, *b.T)
    assert got.shape == (2000,) and 300 < got.sum() < 1700  # both answers well represented
    np.testing.assert_array_equal(got, sat_overlap(a, b))


def _tracks():
    """Ego (row 0) along +x at 1 m/step; row 1 parked at x = 7 m (3, 2, 1 m clear of the ego
    at steps 0, 1, 2); row 2 overlaps row 1, valid at step 0 only; row 3 far away. Boxes 4 x 2."""
    x = np.array([[0.0, 1.0, 2.0], [7.0, 7.0, 7.0], [8.0, 8.0, 8.0], [100.0, 100.0, 100.0]])
    y = np.zeros_like(x)
    valid = np.ones(x.shape, bool)
    valid[2, 1:] = False
    return x, y, np.zeros_like(x), np.full(x.shape, 4.0), np.full(x.shape, 2.0), valid


def test_ego_overlaps_and_its_margin():
    x, y, yaw, length, width, valid = _tracks()
    assert ego_overlaps(x, y, yaw, length, width, valid, 0, 0.0).tolist() == [False, False, False, False]
    assert ego_overlaps(x, y, yaw, length, width, valid, 0, 0.45).tolist() == [False, False, False, False]
    assert ego_overlaps(x, y, yaw, length, width, valid, 0, 0.55).tolist() == [False, True, False, False]
    valid[1, 2] = False  # the 1 m gap is now unobserved: the 2 m one needs a margin over 1 m
    assert not ego_overlaps(x, y, yaw, length, width, valid, 0, 0.95).any()
    assert ego_overlaps(x, y, yaw, length, width, valid, 0, 1.05).tolist() == [False, True, False, False]
    valid[0, 1] = False  # nor is the ego at step 1: only the 3 m gap of step 0 is left
    assert not ego_overlaps(x, y, yaw, length, width, valid, 0, 1.45).any()
    assert ego_overlaps(x, y, yaw, length, width, valid, 0, 1.55)[1]


def test_pair_overlaps_lists_pairs_among_rows():
    x, y, yaw, length, width, valid = _tracks()
    assert pair_overlaps(x, y, yaw, length, width, valid, np.array([0, 1, 2, 3])) == [(1, 2)]
    assert pair_overlaps(x, y, yaw, length, width, valid, np.array([0, 2, 3])) == []
    assert pair_overlaps(x, y, yaw, length, width, valid, np.array([1])) == []
    valid[2, 0] = False
    assert pair_overlaps(x, y, yaw, length, width, valid, np.array([1, 2])) == []
