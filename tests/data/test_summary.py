"""Clip summaries (``data/summary``) and the unexplained waits of the logged expert (issue 33:
a planner that drives through an unmodelled red light must not decide EP-Mean)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rad2cli.data.summary import clip_summaries, clip_summary, expert_waits


def test_clip_summary_known_answers(clip_factory):
    c = clip_factory("s", steps=51, speed=8.0)  # 5 s at 8 m/s along +x
    assert clip_summary(c) == {"clip_id": "s", "scenario": "unknown", "duration_s": pytest.approx(5.0), "tracks": 3,
                               "map_elements": 7, "ego_distance_m": pytest.approx(40.0),
                               "ego_max_speed_mps": pytest.approx(8.0)}
    c.valid[0, 10:] = False  # only the first second observed: 0.9 s of travel
    assert clip_summary(c)["ego_distance_m"] == pytest.approx(7.2)
    c.valid[0, 1:] = False
    assert clip_summary(c)["ego_distance_m"] == 0.0
    assert [r["clip_id"] for r in clip_summaries([clip_factory("a"), clip_factory("b")])] == ["a", "b"]


def _standing(clip):
    """The clip with its ego standing at the origin throughout."""
    e = clip.ego_index
    clip.x[e] = 0.0
    clip.vx[e] = 0.0
    return clip


def test_a_standing_expert_with_no_one_ahead_waits(clip_factory):
    alone = _standing(clip_factory("w", lead_gap=200.0))  # the lead is far ahead: nothing explains the stop
    assert expert_waits(alone)
    queued = _standing(clip_factory("q", lead_gap=8.0, lead_speed=0.0))  # a stopped car 8 m ahead
    assert not expert_waits(queued)
    assert not expert_waits(clip_factory("m"))  # driving at 10 m/s
    short = clip_factory("s", lead_gap=200.0)
    short.vx[short.ego_index][10:25] = 0.0  # stands 1.5 s: under WAIT_MIN_S
    assert not expert_waits(short)
    long_ = clip_factory("l", lead_gap=200.0)
    long_.vx[long_.ego_index][10:31] = 0.0  # 2.1 s
    assert expert_waits(long_)


def test_by_wait_splits_the_metrics_by_the_flag():
    from rad2cli.recipes.evaluate import by_wait

    roll = pd.DataFrame({"planner": ["p"] * 4, "clip_id": ["a", "b", "c", "d"], "group": ["other"] * 4,
                         "min_ttc": [3.0] * 4, "collided": [True, False, False, False], "at_fault": [True, False] * 2,
                         "off_road": [False] * 4, "rho": [1.0, 1.0, 9.0, 1.0], "reward": [0.0] * 4})
    t = by_wait(roll, {"c"})
    assert list(t.expert_waits) == [False, True] and list(t.n) == [3, 1]
    np.testing.assert_allclose(t.CR, [1 / 3, 0.0])
    assert t["EP-Mean"].iloc[0] < 2 < t["EP-Mean"].iloc[1]  # the waiting clip's ρ 9 stays out of the rest


def test_the_real_samples_waits(shared_data):
    """nuScenes scene-0553: the expert stands all 20 s with no leader (an unmodelled signal)."""
    from rad2cli.data.sources import scenarionet

    clips = {c.clip_id: c for c in scenarionet.read(shared_data / "scenarionet")}
    assert expert_waits(clips["scene-0553"])
    assert not expert_waits(clips["scene-0655"])  # drives through
