"""Supervised samples: the augmentation bends the target back to the logged path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.samples import AugmentConfig, build_samples, draw


def test_samples_and_targets(clip_factory):
    clips = [clip_factory("a"), clip_factory("b", speed=5.0)]
    ss = build_samples(clips, every=10)
    # 81 steps, the last waypoint 0.5 s ahead must exist: steps 0, 10, ..., 70 per clip
    assert list(ss.step[ss.scene_idx == 0]) == list(range(0, 80, 10))
    assert ss.bev.shape[1:] == (2, 128, 128, 4) and ss.bev.dtype == np.uint8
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
