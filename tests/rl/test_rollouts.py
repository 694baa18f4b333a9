"""RL rollout collection sharded into tasks (``rad2 rl --backend ray``): the same rollout
record and the same training as one in-process call, whatever the sharding or the number
of workers."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
import torch

from rad2cli.rl.rollouts import merge_results, shard_envs
from rad2cli.sim.decisions import DecisionLog
from rad2cli.sim.env import RolloutResult
from rad2cli.sim.selection import Selector


def test_shards_hold_whole_groups_in_order_of_first_appearance():
    scene_idx = np.array([5, 5, 2, 2, 9, 9, 5])
    shards = shard_envs(scene_idx, 2)
    assert [s.tolist() for s in shards] == [[0, 1, 2, 3, 6], [4, 5]]
    assert [s.tolist() for s in shard_envs(scene_idx, 10)] == [list(range(7))]
    # balanced by length: clips 0..5 of 60, 50, 40, 30, 20, 10 steps into 2 tasks of 3,
    # dealt longest first in snake order: task 0 gets 60, 30, 20 (= 110), task 1 50, 40, 10 (= 100)
    lengths = np.array([60, 50, 40, 30, 20, 10])
    shards = shard_envs(np.repeat(np.arange(6), 2), 3, lengths)
    assert [sorted({int(e) // 2 for e in s}) for s in shards] == [[0, 3, 4], [1, 2, 5]]


def test_merge_pads_steps_maps_clips_and_orders_decisions_as_one_call():
    def part(scene_idx, start, T, log_env, log_step):
        B = len(scene_idx)
        n = len(log_env)
        res = RolloutResult(scene_idx=np.asarray(scene_idx), steps=np.ones(B, np.int64), collided=np.zeros(B, bool),
                            at_fault=np.zeros(B, bool), collision_step=-np.ones(B, np.int64),
                            off_road=np.zeros(B, bool), min_ttc=np.full(B, 3.0), ttc=np.arange(B * T, dtype=float).reshape(B, T),
                            progress=np.zeros(B), expert_progress=np.zeros(B), decisions=np.ones(B, np.int64),
                            start=np.asarray(start), step_mask=np.ones((B, T), bool))
        res.decision_log = DecisionLog(env=np.asarray(log_env), scene_idx=np.asarray(scene_idx)[log_env],
                                       rollout=np.zeros(n, np.int64), step=np.asarray(log_step),
                                       pose=np.zeros((n, 3)), motion=np.zeros((n, 3)), candidates=None,
                                       scores=np.zeros((n, 2), np.float32), chosen=np.zeros(n, np.int64),
                                       prob=np.ones(n), chosen_score=np.zeros(n, np.float32), early=np.zeros(n, bool))
        return res

    # shard 0: batch envs 0, 2 (clips 7, 3), 3 steps; shard 1: batch env 1 (clip 4), 2 steps, starts at 1
    a = part([7, 3], [0, 0], 3, [0, 1, 0], [0, 0, 2])
    b = part([4], [1], 2, [0, 0], [1, 3])
    res = merge_results([a, b], [np.array([0, 2]), np.array([1])], 3, 4)
    assert res.scene_idx.tolist() == [7, 4, 3]
    assert res.ttc.shape == (3, 4) and np.isnan(res.ttc[1, 2:]).all() and np.isnan(res.ttc[:, 3]).all()
    assert res.ttc[2, :3].tolist() == [3.0, 4.0, 5.0] and not res.step_mask[1, 2:].any()
    log = res.decision_log
    # loop iteration (step - start) first, then environment: (0,e0) (0,e1) (0,e2) (2,e0) (2,e1)
    assert list(zip((log.step - res.start[log.env]).tolist(), log.env.tolist())) == [(0, 0), (0, 1), (0, 2), (2, 0),
                                                                                   (2, 1)]
    assert log.scene_idx.tolist() == [7, 4, 3, 7, 4]


@pytest.fixture(scope="module")
def batch(curated, tmp_path_factory):
    """A batch of the tiny curated train clips (G = 2), its planner spec and the packed scene."""
    import os

    from rad2cli.data.store import open_dataset
    from rad2cli.engine.checkpoints import run_checkpoint
    from rad2cli.models.checkpoint import load_generator, save_checkpoint
    from rad2cli.models.discriminator import Discriminator
    from rad2cli.sim.env import EnvConfig
    from rad2cli.sim.scene import pack_scenes
    from rad2cli.engine.closed_loop import PlannerSpec
    from rad2cli.tracking.runs import find_run

    os.environ["RAD2_HOME"] = str(curated["home"])
    ds = open_dataset(curated["curated"])
    ids = sorted(ds.subsets["safety/train"] + ds.subsets["efficiency/train"])[:3]
    scene = pack_scenes(ds.clips(ids))
    ckpt = run_checkpoint(find_run(curated["pretrain"])).resolve()
    gen = load_generator(ckpt)
    torch.manual_seed(0)
    disc = Discriminator(gen.cfg, gen.plan_cfg, gen.obs_cfg, gen.bev_cfg)
    disc.init_from_generator(gen)
    dpath = save_checkpoint(disc, tmp_path_factory.mktemp("d") / "disc.safetensors")
    spec = PlannerSpec("generator", checkpoint=str(ckpt), candidates=4, steps=1, discriminator=str(dpath), label="rad2")
    scene_idx = np.array([2, 2, 0, 0, 1, 1])
    rollout_idx = np.array([6, 7, 6, 7, 6, 7])
    return dict(ds=ds, scene=scene, spec=spec, scene_idx=scene_idx, rollout_idx=rollout_idx,
                env=EnvConfig(plan=gen.plan_cfg, obs=gen.obs_cfg, bev=gen.bev_cfg))


def _collect(b, per, backend=None):
    from rad2cli.rl.rollouts import collect_batch
    from rad2cli.sim.bev import RasterProvider
    from rad2cli.engine.closed_loop import build_planner

    kw = (dict(remote=(backend, str(b["ds"].path), b["spec"])) if backend is not None
          else dict(local=(build_planner(b["spec"]), RasterProvider(b["env"].bev))))
    return collect_batch(b["scene"], b["scene_idx"], b["rollout_idx"], Selector("softmax-z", 0.25), b["env"], 3, per, **kw)


def _assert_same(a: RolloutResult, b: RolloutResult):
    for f in fields(RolloutResult):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "decision_log":
            for g in fields(DecisionLog):
                np.testing.assert_array_equal(getattr(x, g.name), getattr(y, g.name), err_msg=g.name)
        elif x is None or isinstance(x, float):
            assert x == y, f.name
        else:
            np.testing.assert_array_equal(x, y, err_msg=f.name)


def test_one_task_is_one_in_process_call(batch):
    from rad2cli.sim.bev import RasterProvider
    from rad2cli.sim.rollout import run_closed_loop
    from rad2cli.engine.closed_loop import build_planner

    ref, _ = run_closed_loop(batch["scene"], build_planner(batch["spec"]), batch["env"], scene_idx=batch["scene_idx"],
                             rollout_idx=batch["rollout_idx"], select=Selector("softmax-z", 0.25), seed=3,
                             provider=RasterProvider(batch["env"].bev), record_candidates=True)
    assert len(ref.decision_log) > 6 and ref.ttc.shape[1] == int(batch["scene"].num_steps.max())
    _assert_same(ref, _collect(batch, 3))


@pytest.fixture
def one_thread():
    """The driver's torch on one thread, as every Ray worker runs: torch's multi-threaded
    reductions round differently in the last bit, so bit-equality needs equal threads."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.mark.slow
def test_ray_tasks_give_the_local_record(ray_session, batch, one_thread):
    """One worker here, two in the end-to-end test below."""
    from rad2cli.backends import RayBackend

    ref = _collect(batch, 1)
    assert len(ref.decision_log) > 6
    with RayBackend(num_workers=1) as be:
        _assert_same(ref, _collect(batch, 1, be))


@pytest.mark.slow
def test_rl_on_ray_trains_exactly_as_local(ray_session, curated, monkeypatch, one_thread):
    """Two batches: the second is collected with the weights the first update produced, so
    equal final weights mean each batch's weights reached the workers."""
    from safetensors.torch import load_file
    from typer.testing import CliRunner

    from rad2cli.cli.main import app
    from rad2cli.tracking.runs import find_run, read_metrics

    monkeypatch.setenv("RAD2_HOME", str(curated["home"]))
    base = ["rl", "--dataset", curated["curated"], "--generator", curated["pretrain"], "--group-size", "2", "-M", "4",
            "-K", "1", "--clips-per-batch", "2", "--val-clips", "1", "--eval-every", "2", "--disc-steps", "1",
            "--no-baselines", "--filter-std", "0", "--scorer-steps", "3", "--scorer-clips", "2", "--batches", "2",
            "--seed", "5"]
    runs = []
    for extra in (["--clips-per-task", "1"], ["--backend", "ray", "--workers", "2", "--clips-per-task", "1"]):
        res = CliRunner().invoke(app, base + extra)
        assert res.exit_code == 0, res.output
        runs.append(find_run(res.output.split("rad2 view ")[-1].split()[0]))
    assert runs[1]["config"]["execution"]["backend"] == "ray"
    w = [load_file(f"{r['path']}/checkpoints/discriminator_last.safetensors") for r in runs]
    assert all(torch.equal(w[0][k], w[1][k]) for k in w[0])
    m = [read_metrics(r["path"]).query("name == 'rollout/reward_mean'").value.tolist() for r in runs]
    assert m[0] == m[1] and len(m[0]) == 2
