"""Log replay through the iLQR tracker: no at-fault collision and EP-Mean ≥ 0.95 on every
real sample in ../shared/data and on synthetic clips of every family, with the other road
users replaying their logs or reacting (IDM): a faithful ego gives reactive agents nothing
to react to."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.sim.env import EnvConfig
from rad2cli.sim.metrics import progress_ratio
from rad2cli.sim.planners import make_planner
from rad2cli.sim.rollout import run_closed_loop
from rad2cli.sim.scene import pack_scenes


AGENTS = pytest.mark.parametrize("agents", ["log", "idm"])


def _check(clips, agents="log"):
    scene = pack_scenes(clips)
    res, _ = run_closed_loop(scene, make_planner("log_replay"), EnvConfig(h_reuse=4, agents=agents))
    rho = progress_ratio(res.progress, res.expert_progress)
    ids = [c.clip_id for c in clips]
    assert not res.at_fault.any(), [i for i, f in zip(ids, res.at_fault) if f]
    assert not res.off_road.any(), [i for i, f in zip(ids, res.off_road) if f]
    assert np.mean(np.clip(rho, 0, 1)) >= 0.95, dict(zip(ids, rho.round(3)))
    return res


@AGENTS
@pytest.mark.parametrize("source", ["av2", "womd", "scenarionet"])
def test_real_logs(shared_data, source, agents):
    from rad2cli.data.sources import av2, scenarionet, womd

    mod = {"av2": av2, "womd": womd, "scenarionet": scenarionet}[source]
    _check(list(mod.read(shared_data / source)), agents)


@AGENTS
def test_synthetic_every_family(agents):
    from rad2cli.data.sources.synthetic import SCENARIOS, generate

    clips = list(generate(2 * len(SCENARIOS), seed=5))
    assert {c.scenario for c in clips} == set(SCENARIOS)
    res = _check(clips, agents)
    assert not res.collided.any()
