"""Compiled nearest-point searches: identical to the numpy expressions they replace."""

import numpy as np

from rad2cli.nearest import nearest_vertex, piece_distances


def test_piece_distances_equal_numpy_bit_for_bit():
    rng = np.random.default_rng(0)
    S, E, P, B = 5, 37, 10, 23
    pts = rng.uniform(-80, 80, (S, E, P, 2))
    mask = rng.random((S, E)) < 0.8
    scene_idx = rng.integers(0, S, B)
    xy = rng.uniform(-60, 60, (B, 2))
    got = piece_distances(pts, mask, scene_idx, xy, 50.0)

    d = pts[scene_idx] - xy[:, None, None]
    want = np.sqrt((d[..., 0] ** 2 + d[..., 1] ** 2).min(-1))
    want[~mask[scene_idx] | (want > 50.0)] = np.inf
    assert np.array_equal(got, want)
    assert np.isinf(got).any() and np.isfinite(got).any()  # both branches exercised


def test_piece_distance_by_hand():
    pts = np.array([[[[3.0, 4.0], [6.0, 8.0]], [[0.0, 1.0], [0.0, 2.0]]]])  # one scene, 2 pieces of 2 points
    got = piece_distances(pts, np.array([[True, False]]), np.array([0, 0]), np.array([[0.0, 0.0], [6.0, 8.0]]), 9.0)
    assert got.tolist() == [[5.0, np.inf], [0.0, np.inf]]  # masked piece is inf wherever it is


def test_nearest_vertex_equals_argmin_with_ties_and_lengths():
    rng = np.random.default_rng(1)
    B, Q, R = 17, 3, 60
    lines = np.round(rng.uniform(-20, 20, (B, R, 2)))  # integer grid: exact ties occur
    pts = np.round(rng.uniform(-20, 20, (B, Q, 2)))
    n = rng.integers(1, R + 1, B)
    d2 = ((pts[:, :, None] - lines[:, None]) ** 2).sum(-1)
    assert np.array_equal(nearest_vertex(pts, lines), np.argmin(d2, -1))
    d2 = np.where(np.arange(R)[None, None] >= n[:, None, None], np.inf, d2)
    assert np.array_equal(nearest_vertex(pts, lines, n), np.argmin(d2, -1))


def test_nearest_vertex_first_on_ties_and_at_least_one_vertex():
    lines = np.array([[[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]]])
    assert nearest_vertex(np.zeros((1, 1, 2)), lines).tolist() == [[0]]  # three-way tie
    assert nearest_vertex(np.array([[[-1.0, 0.0]]]), lines, np.array([0])).tolist() == [[0]]  # n clipped to 1
