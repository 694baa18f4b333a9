"""Supervised samples: the augmentation bends the target back to the logged path; lazy,
cached and streamed samples are the same samples."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.engine.samples import AugmentConfig, SampleSource, build_samples, chunked_order, draw, fixed_chunks


def test_samples_and_targets(clip_factory):
    clips = [clip_factory("a"), clip_factory("b", speed=5.0)]
    ss = build_samples(clips, every=10)
    # 81 steps, the last waypoint 0.5 s ahead must exist: steps 0, 10, ..., 70 per clip
    assert list(ss.step[ss.scene_idx == 0]) == list(range(0, 80, 10))
    assert ss.bev is None  # rasterised when drawn
    assert ss.reference(np.array([0, 8])).shape == (2, 2, 128, 128, 4)
    obs, target, mask, pose = draw(ss, np.array([0, 8]))
    # straight road at constant speed: waypoint k is v * 0.5 k ahead
    t = 0.5 * np.arange(1, 9)
    np.testing.assert_allclose(target[0, :, 0].numpy(), 10 * t, atol=1e-4)
    np.testing.assert_allclose(target[1, :, 0].numpy(), 5 * t, atol=1e-4)
    assert mask.all() and obs.ego[0, 0].item() == pytest.approx(10.0)
    np.testing.assert_allclose(pose[0], [0, 0, 0])


def test_augmented_target_returns_to_the_log(clip_factory):
    ss = build_samples([clip_factory("a")], every=10)
    aug = AugmentConfig(prob=1.0, lateral_m=1.5, longitudinal_m=0.0, yaw_rad=0.0, recover_s=2.0)
    obs, target, mask, pose = draw(ss, np.array([2]), np.random.default_rng(0), aug)
    lat = pose[0, 1]  # the log drives along y = 0 with yaw 0, so the offset is pure lateral
    assert 0 < abs(lat) <= 1.5
    y = target[0, :, 1].numpy()
    t = 0.5 * np.arange(1, 9)
    # ego frame y of the logged path is -lat; the target starts at the offset and meets it by 2 s
    np.testing.assert_allclose(y, -lat * np.clip(t / 2.0, 0, 1), atol=1e-4)
    # the vector inputs see the world from the displaced pose: the lead is 30 m ahead of the log
    agents = obs.agents[0, :, -1]
    lead = agents[np.argmin(np.abs(agents[:, 0].numpy() - 30.0))]
    assert lead[0].item() == pytest.approx(30.0, abs=1e-3) and lead[1].item() == pytest.approx(-lat, abs=1e-3)


def test_no_usable_steps(clip_factory):
    c = clip_factory("a")
    valid = c.valid.copy()
    valid[0, ::5] = False  # the ego is unobserved at every sampled step
    c = replace(c, valid=valid)
    with pytest.raises(Rad2InputError, match="no usable steps"):
        build_samples([c], every=5)


def test_cached_and_lazy_draws_agree(clip_factory):
    clips = [clip_factory("a"), clip_factory("b", speed=5.0)]
    lazy = build_samples(clips, every=10)
    cached = build_samples(clips, every=10, cache=True)
    assert cached.bev.shape == (len(cached), 2, 128, 128, 4) and cached.bev.dtype == np.uint8
    np.testing.assert_array_equal(cached.reference(np.arange(len(cached))), lazy.reference(np.arange(len(lazy))))
    idx = np.array([3, 0, 12])
    a = draw(lazy, idx, np.random.default_rng(5), AugmentConfig(prob=1.0))
    b = draw(cached, idx, np.random.default_rng(5), AugmentConfig(prob=1.0))
    for x, y in zip(a[1:3], b[1:3]):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(a[0].bev.numpy(), b[0].bev.numpy())


def test_chunked_order_is_a_permutation_grouped_by_chunk():
    clip_of_sample = np.repeat(np.arange(10), 3)  # 10 clips, 3 samples each
    order, chunk = chunked_order(clip_of_sample, 10, 4, np.random.default_rng(0))
    assert sorted(order.tolist()) == list(range(30))
    assert sorted(np.bincount(chunk).tolist()) == [2, 4, 4]
    runs = chunk[clip_of_sample[order]]
    assert (np.diff(runs) != 0).sum() == 2  # each chunk's samples are contiguous in the order
    again, _ = chunked_order(clip_of_sample, 10, 4, np.random.default_rng(0))
    np.testing.assert_array_equal(order, again)
    assert fixed_chunks(5, 2).tolist() == [0, 0, 1, 1, 2]


def test_source_streams_the_same_samples(clip_factory):
    clips = {c.clip_id: c for c in (clip_factory(f"c{i}", speed=4.0 + i) for i in range(5))}
    loads = []

    def load(ids):
        loads.append(list(ids))
        return [clips[i] for i in ids]

    ids = list(clips)
    src = SampleSource(load, ids, 10, chunk_clips=2)
    whole = build_samples([clips[i] for i in ids], every=10)
    assert len(src) == len(whole) == 40
    np.testing.assert_array_equal(src.step, whole.step)
    np.testing.assert_array_equal(src.clip, whole.scene_idx)
    loads.clear()
    order, chunk = chunked_order(src.clip, src.num_clips, 2, np.random.default_rng(1))
    idx = order[6:14]  # may straddle two chunks
    obs, target, mask, pose = src.draw(idx, chunk, np.random.default_rng(2), AugmentConfig(prob=0.0))
    ref = draw(whole, idx)
    np.testing.assert_allclose(target.numpy(), ref[1].numpy(), atol=1e-5)
    np.testing.assert_array_equal(pose, ref[3])
    np.testing.assert_array_equal(obs.bev.numpy(), ref[0].bev.numpy())
    assert all(len(x) <= 2 for x in loads) and len(loads) <= 2  # only the chunks it needed
    # drawing from chunks in fixed clip order too
    obs2, *_ = src.draw(np.arange(40), fixed_chunks(5, 2))
    np.testing.assert_array_equal(obs2.bev.numpy(), draw(whole, np.arange(40))[0].bev.numpy())
