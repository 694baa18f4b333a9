"""Trajectory anchors of the truncated sampler: seeded k-means, fitting anchors to expert
residuals, and which anchor each candidate starts from."""

import pytest
import torch


def seeded(seed=0):
    return torch.Generator().manual_seed(seed)


def test_kmeans_known_answer():
    from rad2cli.models.anchors import fit_anchors, kmeans

    x = torch.tensor([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [10.0, 0.0], [10.0, 2.0], [0.0, 10.0]])
    for seed in range(5):
        c, assign, inertia = kmeans(x, 3, seed)
        # sorted by cluster size: the three points near 0, the pair at x = 10, the single point
        torch.testing.assert_close(c, torch.tensor([[1 / 3, 1 / 3], [10.0, 1.0], [0.0, 10.0]], dtype=torch.float64))
        assert assign.tolist() == [0, 0, 0, 1, 1, 2]
        assert inertia == pytest.approx((2 / 9 + 5 / 9 + 5 / 9 + 1 + 1 + 0) / 6)  # squared distances to the centres
    c1, _, _ = kmeans(x, 1, 0)
    torch.testing.assert_close(c1[0], x.double().mean(0))
    with pytest.raises(ValueError):
        kmeans(x, 7, 0)
    # fit_anchors: masked waypoints count as the CV prior (0); fewer futures than anchors repeat
    z0 = torch.tensor([[[1.0, 1.0], [2.0, 2.0]], [[-1.0, 0.0], [9.0, 9.0]]])
    mask = torch.tensor([[True, True], [True, False]])
    a, info = fit_anchors(z0, mask, 2, seed=0)
    assert a.shape == (2, 2, 2) and info["samples"] == 2
    assert sorted(a.flatten(1).tolist()) == [[-1.0, 0.0, 0.0, 0.0], [1.0, 1.0, 2.0, 2.0]]
    a3, _ = fit_anchors(z0, mask, 3, seed=0)
    assert a3.shape == (3, 2, 2)


def test_anchor_index_uniform_rule_repeats_or_takes_a_seeded_subset():
    from rad2cli.models.anchors import anchor_index, anchor_keys

    # M ≥ N_a: candidate m starts from anchor m mod N_a, whatever the keys
    keys = anchor_keys(2, 3, seeded(0))
    assert keys.shape == (2, 3) and ((keys >= 0) & (keys < 1)).all()
    assert anchor_index(keys, 7).tolist() == [[0, 1, 2, 0, 1, 2, 0]] * 2
    assert anchor_index(torch.zeros(1, 3), 3).tolist() == [[0, 1, 2]]
    # M < N_a: the M anchors with the smallest keys, in anchor order: per scene, fixed by the seed
    assert anchor_index(torch.tensor([[0.9, 0.1, 0.5, 0.3]]), 2).tolist() == [[1, 3]]
    sub = anchor_index(anchor_keys(4, 10, seeded(5)), 3)
    assert torch.equal(sub, anchor_index(anchor_keys(4, 10, seeded(5)), 3))
    assert all(len(set(r)) == 3 and r == sorted(r) and max(r) < 10 for r in sub.tolist())
    assert not torch.equal(sub, anchor_index(anchor_keys(4, 10, seeded(6)), 3))
    assert len({tuple(r) for r in sub.tolist()}) > 1  # scenes get their own subsets


def test_anchor_index_learned_prior_is_systematic_resampling():
    """Anchor k gets ⌊M·p_k⌋ or ⌈M·p_k⌉ candidates; the offset is the scene's first key."""
    from rad2cli.models.anchors import anchor_index

    probs = torch.tensor([[0.5, 0.25, 0.0, 0.25], [0.1, 0.1, 0.1, 0.7]])
    # positions (u + j) / M, u = 0.5, M = 4: 0.125, 0.375, 0.625, 0.875 against the cdfs
    # (0.5, 0.75, 0.75, 1) and (0.1, 0.2, 0.3, 1)
    assert anchor_index(torch.tensor([[0.5, 0.0, 0.0, 0.0]] * 2), 4, probs).tolist() == [[0, 0, 1, 3], [1, 3, 3, 3]]
    # M = 10 ≥ N_a: counts 5, 2 or 3, 0, 2 or 3 whatever u; M = 2: positions u/2, (u+1)/2
    for u in (0.0, 0.3, 0.99):
        keys = torch.full((2, 4), u)
        counts = torch.stack([torch.bincount(r, minlength=4) for r in anchor_index(keys, 10, probs)])
        assert counts[0, 0] == 5 and counts[0, 2] == 0 and counts[0].sum() == 10
        assert counts[1, 3] in (7, 8) and all(c in (0, 1, 2) for c in counts[1, :3].tolist())
    assert anchor_index(torch.tensor([[0.1] * 4, [0.9] * 4]), 2, probs[:1].expand(2, 4)).tolist() == [[0, 1], [0, 3]]


def test_kmeans_is_seeded_and_refits_an_emptied_cluster():
    from rad2cli.models.anchors import kmeans

    x = torch.randn(200, 4, generator=seeded(1))
    a, b = kmeans(x, 6, seed=3), kmeans(x, 6, seed=3)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1]) and a[2] == b[2]
    counts = torch.bincount(a[1], minlength=6)
    assert (counts[:-1] >= counts[1:]).all() and counts.sum() == 200  # sorted by cluster size
    # each point is assigned its nearest centre, and the inertia is the mean squared distance to it
    assert torch.equal(a[1], torch.cdist(x.double(), a[0]).argmin(1))
    assert a[2] == pytest.approx(float(((x.double() - a[0][a[1]]) ** 2).sum(1).mean()))
    # 3 distinct points, k = 3 with duplicates: every point its own centre, inertia 0
    dup = torch.tensor([[0.0], [0.0], [0.0], [5.0], [9.0]])
    c, assign, inertia = kmeans(dup, 3, seed=0)
    assert sorted(c.flatten().tolist()) == [0.0, 5.0, 9.0] and inertia == 0.0
    assert c[0].item() == 0.0 and assign.tolist()[:3] == [0, 0, 0]  # the largest cluster first


def test_fit_anchors_errors_and_keys():
    from rad2cli.models.anchors import anchor_keys, fit_anchors

    with pytest.raises(ValueError, match="no expert futures"):
        fit_anchors(torch.zeros(0, 8, 2), torch.zeros(0, 8, dtype=torch.bool), 4, seed=0)
    z0 = torch.randn(50, 8, 2, generator=seeded(2))
    a, info = fit_anchors(z0, torch.ones(50, 8, dtype=torch.bool), 4, seed=0)
    assert a.shape == (4, 8, 2) and a.dtype == torch.float32 and info["samples"] == 50 and info["inertia"] > 0
    k1, k2 = anchor_keys(3, 5, seeded(4)), anchor_keys(3, 5, seeded(4))
    assert k1.shape == (3, 5) and torch.equal(k1, k2) and not torch.equal(k1, anchor_keys(3, 5, seeded(5)))
