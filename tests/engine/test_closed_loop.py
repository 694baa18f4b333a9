"""The closed-loop engine: chunks of clips by reference, the worker caches, planners built
from specs, and closed_loop's tables on hand-built clips (known answers: a stopped car
12 m ahead is hit at step 8; a free road gives speed × 8 s of progress)."""

from __future__ import annotations

import pickle

import pytest

from rad2cli.backends import LocalBackend
from rad2cli.engine.closed_loop import (ChunkSpec, PlannerSpec, build_planner, cached, chunk_specs, closed_loop,
                                        closed_loop_inputs)
from rad2cli.errors import Rad2InputError
from rad2cli.sim.env import EnvConfig
from rad2cli.sim.planners import make_planner


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    from rad2cli.data.sources.synthetic import generate
    from rad2cli.data.store import write_dataset

    root = tmp_path_factory.mktemp("cl") / "datasets"
    return write_dataset("cl", list(generate(6, seed=2)), source="synthetic", root=root, chunk_clips=4)


@pytest.fixture
def clips(clip_factory):
    """Free road at 10 m/s; a stopped car 12 m ahead (bumpers 7.5 m apart); free road at 5 m/s."""
    return [clip_factory("free"), clip_factory("stopped", lead_gap=12.0, lead_speed=0.0),
            clip_factory("slow", speed=5.0)]


def _baselines():
    return [(make_planner("log_replay"), "argmax", True), (make_planner("constant_velocity"), "argmax", False)]


def test_chunk_specs_are_small_references(ds):
    specs = chunk_specs(ds.clip_ids, [PlannerSpec("pdm")], EnvConfig(), seed=3, batch=4, rollouts=2,
                        dataset_path=str(ds.path), groups={ds.clip_ids[0]: "safety"})
    assert [len(s.clip_ids) for s in specs] == [2, 2, 2] and [s.first for s in specs] == [0, 2, 4]
    assert specs[0].groups == {ds.clip_ids[0]: "safety"} and specs[1].groups == {}
    assert all(s.clips is None for s in specs) and all(s.seed == 3 and s.rollouts == 2 for s in specs)
    assert len(pickle.dumps(specs[0])) < 4000  # ids, names, numbers: no clips, no models
    assert [len(s.clip_ids) for s in chunk_specs(ds.clip_ids, [], EnvConfig(), batch=4, rollouts=8)] == [1] * 6
    with pytest.raises(Rad2InputError, match="--rollouts must be at least 1"):
        chunk_specs(ds.clip_ids, [], EnvConfig(), rollouts=0)


def test_chunk_spec_shard_key_is_first_clip():
    assert ChunkSpec(("c7", "c8"), (), EnvConfig(), 0).shard_key == "c7"
    assert ChunkSpec((), (), EnvConfig(), 0).shard_key == ""


def test_worker_cache_keeps_the_most_recent_entries():
    built = []

    def build(k):
        return lambda: built.append(k) or f"v{k}"

    keys = [("test-cache", i) for i in range(5)]
    assert [cached("datasets", k, build(k)) for k in keys[:4]] == ["v" + str(k) for k in keys[:4]]
    assert cached("datasets", keys[0], build(keys[0])) == f"v{keys[0]}"  # a hit: touched, not rebuilt
    cached("datasets", keys[4], build(keys[4]))  # 4 entries: the least recent (keys[1]) goes
    cached("datasets", keys[0], build(keys[0]))
    cached("datasets", keys[1], build(keys[1]))
    assert built == keys[:5] + [keys[1]]


def test_planner_specs_build_baselines_once_and_refuse_a_generator_without_checkpoint():
    a, b = build_planner(PlannerSpec("pdm", label="pdm (spec test)")), build_planner(PlannerSpec("pdm", label="pdm (spec test)"))
    assert a is b and a.name == "pdm (spec test)"
    with pytest.raises(Rad2InputError, match="needs a checkpoint"):
        PlannerSpec("generator")


def test_closed_loop_known_answers_on_hand_built_clips(clips):
    tab, traces, results = closed_loop(clips, _baselines(), EnvConfig(), record=2, batch=2)
    assert list(tab.planner) == ["log_replay"] * 3 + ["constant_velocity"] * 3  # planner order, then clip order
    for _, r in tab.groupby("planner"):
        r = r.set_index("clip_id")
        assert list(r.collided) == [False, True, False]
        # 7.5 m between bumpers closed at 10 m/s: overlap first at t = 0.8 s
        assert r.loc["stopped", "collision_step"] == 8 and r.loc["stopped", "progress_m"] == pytest.approx(8.0)
        assert r.loc["free", "progress_m"] == pytest.approx(80.0) and r.loc["slow", "progress_m"] == pytest.approx(40.0)
        assert list(r.rho) == pytest.approx([1.0, 1.0, 1.0])
    assert sorted(t.rollout for t in traces) == [0, 1]  # the first 2 clips (across chunks), traced planner only
    assert results == []


def test_closed_loop_tables_depend_neither_on_batch_nor_on_chunks(clips):
    a, _, _ = closed_loop(clips, _baselines(), EnvConfig(), batch=1, rollouts=2)
    b, _, res = closed_loop(clips, _baselines(), EnvConfig(), batch=64, rollouts=2, keep_results=True)
    assert list(b.rollout) == [0, 1] * 6 and list(b.clip_id[:6]) == ["free", "free", "stopped", "stopped", "slow", "slow"]
    assert list(a.env) == [0, 1] * 6 and list(b.env) == [0, 1, 2, 3, 4, 5] * 2  # the env index within a chunk
    assert a.drop(columns="env").equals(b.drop(columns="env"))
    assert [(name, len(scene.clip_ids)) for name, scene, _ in res] == [("log_replay", 3), ("constant_velocity", 3)]


def test_closed_loop_inputs_and_what_closed_loop_refuses(ds):
    local = closed_loop_inputs(LocalBackend(), ds, ["a"], ["clip"], local=["built"], remote=["spec"])
    assert local == {"clips": ["clip"], "planners": ["built"]}

    class Remote:
        name = "ray"

    assert closed_loop_inputs(Remote(), ds, ["a"], None, local=["built"], remote=["spec"]) == {
        "clips": None, "planners": ["spec"], "dataset": ds, "clip_ids": ["a"]}
    with pytest.raises(ValueError, match="needs clips, or dataset and clip_ids"):
        closed_loop(None, _baselines(), EnvConfig())
    tab, _, _ = closed_loop(None, [PlannerSpec("log_replay")], EnvConfig(), dataset=ds, clip_ids=ds.clip_ids[:2])
    assert list(tab.clip_id) == ds.clip_ids[:2]  # workers' path: clips read from the dataset by id
