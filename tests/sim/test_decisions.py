"""The decision log (keys, not observations), its recorder, and the per-environment seeds
that make rollouts independent of batching."""

from __future__ import annotations

from dataclasses import fields
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from rad2cli.sim.decisions import DecisionLog, DecisionRecorder, clip_key, env_rngs


def test_clip_key_is_a_stable_63_bit_hash():
    assert clip_key("clip-0") == 869946694311627289  # the first 8 bytes of its SHA-256, little-endian, >> 1
    keys = [clip_key(f"c{i}") for i in range(100)]
    assert len(set(keys)) == 100 and all(0 <= k < 2**63 for k in keys)


def test_env_rngs_do_not_depend_on_the_batch():
    """An environment's stream is fixed by (seed, clip, rollout), not by its neighbours."""
    a = env_rngs(7, ["x", "y", "x"], [0, 0, 1])
    b = env_rngs(7, ["z", "x"], [3, 1])
    draw = lambda gens: [g.random(3).tolist() for g in gens]  # noqa: E731
    da, db = draw(a), draw(b)
    assert da[2] == db[1]  # clip x, rollout 1 in both batches
    assert da[0] != da[2] and da[0] != da[1]  # another rollout, another clip
    assert draw(env_rngs(8, ["x"], [0]))[0] != da[0]  # another seed


def _env(B=3, reactive=False):
    """What the recorder reads from an environment."""
    return SimpleNamespace(
        scene_idx=np.array([2, 0, 1]), t=np.array([10, 20, 30]),
        state=np.arange(B * 6, dtype=float).reshape(B, 6),
        ego_motion=lambda idx: np.stack([np.asarray(idx, float)] * 3, -1),
        agents=SimpleNamespace(reactive=reactive))


def _obs(P):
    return SimpleNamespace(agents=torch.ones(P, 2, 3, 8, dtype=torch.float64), agent_kind=torch.zeros(P, 2, dtype=torch.long),
                           agent_mask=torch.ones(P, 2, 3, dtype=torch.bool))


def test_recorder_keeps_keys_in_the_order_taken():
    env = _env()
    rec = DecisionRecorder(np.array([5, 6, 7]))
    scores = np.array([[0.1, 0.9], [0.7, 0.2]])
    rec.add(env, [2, 0], np.zeros((2, 2, 8, 2)), scores, np.array([1, 0]), np.array([1.0, 0.5]), [False, True])
    env.t = env.t + 8
    rec.add(env, [1], np.ones((1, 2, 8, 2)), np.array([[0.3, 0.4]]), np.array([0]), np.array([0.25]), [False],
            obs=_obs(1))  # log agents: the observation is not kept
    log = rec.log()
    assert len(log) == 3
    assert log.env.tolist() == [2, 0, 1] and log.scene_idx.tolist() == [1, 2, 0] and log.rollout.tolist() == [7, 5, 6]
    assert log.step.tolist() == [30, 10, 28]
    np.testing.assert_array_equal(log.pose, env.state[[2, 0, 1], :3])
    np.testing.assert_array_equal(log.motion[:, 0], [2.0, 0.0, 1.0])
    np.testing.assert_allclose(log.chosen_score, [0.9, 0.7, 0.3], rtol=1e-6)
    assert log.chosen.dtype == np.int64 and log.scores.dtype == np.float32 and log.candidates.dtype == np.float32
    assert log.early.tolist() == [False, True, False] and log.prob.tolist() == [1.0, 0.5, 0.25]
    assert log.agent_feats is None and log.agent_kind is None
    # select and cat: the same rows back
    part = log.select(np.array([False, True, True]))
    assert part.env.tolist() == [0, 1] and part.agent_feats is None
    both = DecisionLog.cat([log.select([0]), None, part])
    for f in fields(DecisionLog):
        a, b = getattr(both, f.name), getattr(log, f.name)
        assert (a is None and b is None) or np.array_equal(a, b), f.name
    # a part that took no decision (an empty recorder's log) joins without losing the candidates
    empty = DecisionRecorder(np.array([0])).log()
    assert len(empty) == 0 and empty.candidates is None
    joined = DecisionLog.cat([empty, log, empty])
    np.testing.assert_array_equal(joined.candidates, log.candidates)
    np.testing.assert_array_equal(joined.scores, log.scores)
    assert len(DecisionLog.cat([empty, empty])) == 0


def test_recorder_options_and_errors():
    env = _env(reactive=True)
    rec = DecisionRecorder(np.zeros(3), candidates=False)
    rec.add(env, [0], np.zeros((1, 2, 8, 2)), np.zeros((1, 2)), np.array([0]), np.array([1.0]), [False], obs=_obs(1))
    log = rec.log()
    assert log.candidates is None  # not recorded
    assert log.agent_feats.shape == (1, 2, 3, 8) and log.agent_feats.dtype == np.float32  # reactive: kept
    assert log.agent_mask.all() and log.agent_kind.shape == (1, 2)
    rec.add(env, [1], np.zeros((1, 3, 8, 2)), np.zeros((1, 3)), np.array([0]), np.array([1.0]), [False], obs=_obs(1))
    with pytest.raises(ValueError, match="candidate count"):
        rec.log()
    empty = DecisionRecorder(np.zeros(3)).log()
    assert len(empty) == 0 and empty.candidates is None and empty.agent_feats is None
    # a log without candidates joined to one with them has none
    with_cand = DecisionLog(**{**{f.name: getattr(log, f.name) for f in fields(DecisionLog)},
                               "candidates": np.zeros((1, 2, 8, 2), np.float32)})
    joined = DecisionLog.cat([with_cand, log])
    assert len(joined) == 2 and joined.candidates is None and joined.agent_feats.shape == (2, 2, 3, 8)
