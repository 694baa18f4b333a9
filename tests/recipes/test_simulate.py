"""``rad2 sim run`` as a recipe: SimConfig's checks, and a run whose tables hold the known
answers of a hand-built dataset (a stopped car 12 m ahead is hit; a free road is not) and
do not depend on the batch."""

from __future__ import annotations

import pandas as pd
import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.recipes.simulate import SimConfig, simulate


@pytest.mark.parametrize("kw,needle", [
    ({"planners": ()}, "name at least one planner"),
    ({"batch": 0}, "--batch must be at least 1"),
    ({"record": -1}, "--record must be at least 0"),
])
def test_bad_settings_are_refused(kw, needle):
    with pytest.raises(Rad2InputError, match=needle):
        SimConfig(**kw)


@pytest.fixture
def hand_built(rad2_home, clip_factory):
    from rad2cli.data.store import write_dataset

    clips = [clip_factory("free", scenario="cruise"), clip_factory("stopped", lead_gap=12.0, lead_speed=0.0,
                                                                   scenario="blocked")]
    write_dataset("hand", clips, source="test", root=rad2_home / "datasets")
    return rad2_home


def test_a_sim_run_writes_its_tables_with_the_known_answers(hand_built):
    events = []
    cfg = SimConfig(planners=("log_replay", "constant_velocity"), record=1)
    run_id, metrics, rollouts = simulate("hand", cfg, seed=0, on_event=lambda k, i: events.append((k, i)))
    run = hand_built / "runs" / run_id
    assert pd.read_parquet(run / "results" / "rollouts.parquet").equals(rollouts)
    assert (run / "results" / "closed_loop.parquet").is_file()
    assert sorted(rollouts[rollouts.collided].clip_id.unique()) == ["stopped"]
    allrows = metrics[metrics.clips == "all"].set_index("planner")
    assert allrows.loc["log_replay", "CR"] == pytest.approx(0.5) and allrows.loc["constant_velocity", "CR"] == pytest.approx(0.5)
    assert ("stage", {"name": "simulating (rollouts)", "total": 4, "unit": "rollouts"}) in events
    assert sum(i["n"] for k, i in events if k == "advance") == 4  # clips × planners


def test_a_sample_of_one_scenario_and_batch_independence(hand_built):
    cfg = SimConfig(planners=("log_replay",), scenario="blocked", record=0)
    _, _, one = simulate("hand", cfg)
    assert list(one.clip_id) == ["stopped"] and bool(one.collided.iloc[0])
    _, _, a = simulate("hand", SimConfig(planners=("constant_velocity",), batch=1, record=0))
    _, _, b = simulate("hand", SimConfig(planners=("constant_velocity",), batch=64, record=0))
    assert a.drop(columns="env").equals(b.drop(columns="env"))
    with pytest.raises(Rad2InputError, match="no clips of scenario 'u_turn'"):
        simulate("hand", SimConfig(scenario="u_turn"))
