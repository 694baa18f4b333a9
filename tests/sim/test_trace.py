"""The viewer traces a rollout leaves (RolloutTrace, recorded by TraceRecorder as a loop
observer): poses every step, candidates at decisions, BEVs every few steps, events."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rad2cli.sim.env import EnvConfig
from rad2cli.sim.planners import LogReplayPlanner
from rad2cli.sim.rollout import run_closed_loop
from rad2cli.sim.scene import pack_scenes
from rad2cli.sim.trace import RolloutTrace
from rad2cli.sim.types import BEVConfig


@pytest.fixture
def traced(clip_factory):
    scene = pack_scenes([clip_factory("a", steps=30), clip_factory("b", steps=20, lead_gap=60.0)])
    res, traces = run_closed_loop(scene, LogReplayPlanner(), EnvConfig(), scene_idx=np.array([0, 1, 0]),
                                  trace_envs=[2, 1], bev_every=5)
    return scene, res, traces


def test_traces_of_the_chosen_environments(traced):
    scene, res, traces = traced
    assert [t.rollout for t in traces] == [1, 2] and [t.clip_id for t in traces] == ["b", "a"]
    for tr, e, s in zip(traces, (1, 2), (1, 0)):
        T = int(res.steps[e]) + 1
        assert tr.ego_pose.shape == (T, 3) and tr.dt == pytest.approx(0.1) and tr.planner == "log_replay"
        np.testing.assert_array_equal(tr.ego_log, scene.ego_log[s, :T])
        assert np.abs(tr.ego_pose[:, :2] - tr.ego_log[:, :2]).max() < 0.5  # log replay follows the log
        assert tr.agent_pose.shape[1:] == (T, 3) and tr.agent_valid.shape[1] == T
        assert list(tr.agent_kind) == ["vehicle", "pedestrian"]  # the lead and the pedestrian (not the ego)
        # decisions every h_reuse steps: a chosen candidate there, NaN candidates elsewhere
        decided = np.flatnonzero(tr.chosen >= 0)
        assert decided.tolist() == list(range(0, T - 1, EnvConfig().h_reuse))
        assert tr.candidates.shape == (T, 1, 8, 2) and np.isfinite(tr.candidates[decided]).all()
        assert np.isnan(tr.candidates[tr.chosen < 0]).all() and np.isnan(tr.scores[tr.chosen < 0]).all()
        # the candidate is in the world frame: its first waypoint is about 0.5 s ahead of the ego
        ahead = tr.candidates[decided, 0, 0] - tr.ego_pose[decided, :2]
        assert np.allclose(ahead[:, 0], 5.0, atol=0.5) and np.allclose(ahead[:, 1], 0.0, atol=0.1)
        # BEVs every 5 steps, channel-first
        assert np.flatnonzero(tr.bev_mask).tolist() == list(range(0, T, 5))
        assert tr.bev_ref.shape == (tr.bev_mask.sum(), 8, 128, 128) and tr.bev_warped.shape == tr.bev_ref.shape
        assert tr.events[-1] == (T - 1, "end of rollout") and tr.bev_config == BEVConfig()


def test_trace_defaults():
    z = np.zeros(0)
    tr = RolloutTrace(clip_id="c", scenario="s", dt=0.1, rollout=0, ego_pose=z, ego_log=z, ego_size=z, agent_pose=z,
                      agent_size=z, agent_valid=z, agent_kind=z, map=(), candidates=z, scores=z, chosen=z, ttc=z,
                      progress=z)
    assert tr.bev_ref is None and tr.bev_warped is None and tr.bev_mask is None
    assert tr.events == [] and tr.planner == "" and tr.signals == () and tr.bev_config == BEVConfig()
    kw = {f.name: getattr(tr, f.name) for f in dataclasses.fields(tr) if f.name not in ("events", "bev_config")}
    RolloutTrace(**kw).events.append((0, "collision"))
    assert RolloutTrace(**kw).events == [] and tr.events == []  # each trace its own event list
