"""Backends: the local loop and Ray workers give the same tables for the same seed,
whatever the number of workers; a worker that dies mid-task is retried.

Ray runs as a local instance (2 CPUs, a 200 MB object store), started once for the module
and shut down after it; the tests skip, saying why, when Ray is missing or cannot start.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from rad2cli.backends import Execution, LocalBackend, RayBackend, make_backend, shard_of
from rad2cli.errors import Rad2InputError
from rad2cli.sim.env import EnvConfig
from rad2cli.engine.closed_loop import PlannerSpec, build_planner, closed_loop


@pytest.fixture(scope="module")
def ray_session(ray_session):  # conftest's instance, plus this module shipped to workers by value
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import this test module
    yield ray_session
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    from rad2cli.data.sources.synthetic import generate
    from rad2cli.data.store import write_dataset

    root = tmp_path_factory.mktemp("bk") / "datasets"
    return write_dataset("bk", list(generate(6, seed=2)), source="synthetic", root=root, chunk_clips=4)


def _square(x):
    return x * x


def _pid_after(x):
    time.sleep(x)
    return os.getpid()


def _die_once(marker):
    """Kills its own worker process the first time (no Python cleanup), succeeds after."""
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return "done"


class _Keyed:
    def __init__(self, t, key):
        self.t, self.shard_key = t, key


def _keyed_pid(item):
    return _pid_after(item.t)


def _bad_input(x):
    raise Rad2InputError(f"clip {x} is broken", clip=str(x))


def test_local_backend_is_an_ordered_loop():
    seen = []
    assert LocalBackend().map(_square, [3, 1, 2], on_result=lambda i, r: seen.append((i, r))) == [9, 1, 4]
    assert seen == [(0, 9), (1, 1), (2, 4)]


def test_shard_is_stable():
    assert shard_of("clip-0001", 2) == 1915148417 % 2 == 1  # crc32, not the salted hash()
    assert [shard_of(k, 2) for k in "abcd"] == [1, 1, 1, 0]
    assert shard_of("x", 1) == 0


def test_bad_backend_options_are_refused(monkeypatch):
    from rad2cli.backends import Execution

    with pytest.raises(Rad2InputError, match="--backend must be one of local, ray"):
        Execution(backend="spark")
    with pytest.raises(Rad2InputError, match="--ray-address needs --backend ray"):
        Execution(ray_address="auto")
    with pytest.raises(Rad2InputError, match="--workers must be at least 1"):
        Execution(backend="ray", workers=0)
    with pytest.raises(Rad2InputError, match="--device must be cpu, cuda or cuda:N, not 'gpu'"):
        Execution(device="gpu")
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    with pytest.raises(Rad2InputError, match=r"install rad2cli\[ray\]"):
        make_backend("ray")


@pytest.mark.parametrize("cmd", [["sim", "run", "--dataset", "x"], ["curate", "--dataset", "x", "--generator", "y"]])
def test_cli_refuses_unknown_backend_with_one_line(tmp_path, cmd):
    env = {**os.environ, "RAD2_HOME": str(tmp_path)}
    out = subprocess.run([sys.executable, "-m", "rad2cli.cli.main", *cmd, "--backend", "dask"],
                         env=env, capture_output=True, text=True)
    assert out.returncode == 2
    assert "--backend must be one of local, ray" in out.stderr and len(out.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_ray_map_keeps_order_and_steals_work(ray_session):
    with RayBackend(num_workers=2) as be:
        assert be.map(_square, list(range(7))) == [x * x for x in range(7)]
        # every item prefers the same worker; the idle one takes some of them
        items = [_Keyed(0.3, "a")] * 6
        pids = be.map(_keyed_pid, items)
        assert len(pids) == 6 and len(set(pids)) == 2
        assert set(pids) == set(be.worker_pids())
        # as few tasks as workers: each worker takes one (the first does not queue both)
        assert len(set(be.map(_keyed_pid, [_Keyed(0.5, "a")] * 2))) == 2
        with pytest.raises(Rad2InputError) as e:  # the worker's own error, not a wrapped traceback
            be.map(_bad_input, [5])
        assert str(e.value).splitlines() == [str(Rad2InputError("clip 5 is broken", clip="5"))]


@pytest.mark.slow
def test_one_task_in_flight_gives_the_next_task_to_the_idle_worker(ray_session):
    # a long task, then two short ones: with two in flight the third is queued behind the
    # long one at once; with one it goes to the worker that finished the short one
    with RayBackend(num_workers=2, in_flight=2) as be:
        pids = be.map(_pid_after, [1.0, 0.05, 0.05])
        assert pids[2] == pids[0] != pids[1]
    with RayBackend(num_workers=2, in_flight=1) as be:
        pids = be.map(_pid_after, [1.0, 0.05, 0.05])
        assert pids[2] == pids[1] != pids[0]


@pytest.mark.slow
def test_ray_retries_a_task_whose_worker_died(ray_session, tmp_path):
    marker = str(tmp_path / "died-once")
    with RayBackend(num_workers=1, max_retries=2) as be:
        assert be.map(_die_once, [marker]) == ["done"]
    assert os.path.exists(marker)


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_closed_loop_same_on_local_and_ray(ray_session, ds, workers):
    ids = ds.clip_ids
    specs = [PlannerSpec("pdm", "uniform", traced=True), PlannerSpec("constant_velocity")]  # random choices: seeds
    kw = dict(seed=4, batch=4, rollouts=2, record=3, groups=ds.objectives())
    a, ta, _ = closed_loop(ds.clips(ids), [(build_planner(s), s.select, s.traced) for s in specs],
                           EnvConfig(), **kw)
    with RayBackend(num_workers=workers) as be:
        b, tb, _ = closed_loop(None, specs, EnvConfig(), dataset=ds, clip_ids=ids, backend=be, **kw)
    assert len(a) == 2 * 6 * 2 and list(a.planner.unique()) == ["pdm", "constant_velocity"]
    pd.testing.assert_frame_equal(a, b)
    assert [t.rollout for t in ta] == [t.rollout for t in tb] == [0, 1, 2]
    for x, y in zip(ta, tb):
        np.testing.assert_array_equal(x.ego_pose, y.ego_pose)
    c, _, _ = closed_loop(None, specs, EnvConfig(), dataset=ds, clip_ids=ids, **{**kw, "seed": 5})
    assert not c.drop(columns="env").equals(a.drop(columns="env"))  # the seed matters


def test_ray_backend_refuses_clip_objects_and_built_planners(ray_session, ds):
    from rad2cli.sim.planners import make_planner

    with RayBackend(num_workers=1) as be:
        with pytest.raises(ValueError, match="reads clips itself"):
            closed_loop(ds.clips(ds.clip_ids[:1]), [PlannerSpec("pdm")], EnvConfig(), backend=be)
        with pytest.raises(ValueError, match="PlannerSpecs"):
            closed_loop(None, [(make_planner("pdm"), "argmax", False)], EnvConfig(), dataset=ds,
                        clip_ids=ds.clip_ids[:1], backend=be)


@pytest.mark.slow
def test_sim_run_on_ray_survives_a_killed_worker(ray_session, ds, monkeypatch, tmp_path):
    """Kill one worker process (SIGKILL) while ``rad2 sim run --backend ray`` runs: its
    task is retried and the tables equal the local run's."""
    import rad2cli.backends as backends
    from rad2cli.recipes.simulate import SimConfig, simulate
    from rad2cli.tracking.runs import find_run

    home = ds.path.parents[2]
    monkeypatch.setenv("RAD2_HOME", str(home))
    made = []
    real = backends.make_backend

    def spy(*a, **k):
        be = real(*a, **k)
        if be.name == "ray":
            be.pids = be.worker_pids()
            made.append(be)
        return be

    monkeypatch.setattr(backends, "make_backend", spy)
    killed = []

    def on_event(kind, info):  # after the first chunk arrives: kill a worker mid-run
        if kind == "advance" and made and not killed:
            victim = made[0].pids[1]
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    cfg = SimConfig(planners=("pdm", "constant_velocity"), batch=1, record=0, execution=Execution("ray", workers=2))
    rid, m_ray, r_ray = simulate("bk", cfg, seed=7, on_event=on_event)
    assert killed, "no worker was killed"
    assert find_run(rid)["status"] == "finished"
    _, m_loc, r_loc = simulate("bk", SimConfig(planners=("pdm", "constant_velocity"), batch=1, record=0), seed=7)
    pd.testing.assert_frame_equal(r_ray, r_loc)
    pd.testing.assert_frame_equal(m_ray, m_loc)


@pytest.mark.slow
def test_generator_spec_on_workers_and_new_weights(ray_session, tiny_chain, monkeypatch):
    """``rad2 eval --backend ray``: workers load the generator from its checkpoint; the
    closed-loop table equals the local one. New weights reach a built planner by version."""
    import torch

    from rad2cli.recipes.evaluate import EvalConfig, evaluate
    from rad2cli.engine.checkpoints import run_checkpoint
    from rad2cli.tracking.runs import find_run

    monkeypatch.setenv("RAD2_HOME", str(tiny_chain["home"]))
    kw = dict(candidates=4, sample_steps=2, baselines=("constant_velocity",), record=1, batch=4)
    _, ol_a, cl_a = evaluate(tiny_chain["pretrain"], clips=3, cfg=EvalConfig(**kw), seed=1)
    _, ol_b, cl_b = evaluate(tiny_chain["pretrain"], clips=3, cfg=EvalConfig(**kw, execution=Execution("ray", workers=2)),
                              seed=1)
    pd.testing.assert_frame_equal(cl_a, cl_b)
    pd.testing.assert_frame_equal(ol_a, ol_b)

    ckpt = str(run_checkpoint(find_run(tiny_chain["pretrain"])).resolve())
    p0 = build_planner(PlannerSpec("generator", checkpoint=ckpt, candidates=4, steps=2))
    state = {k: torch.zeros_like(v) for k, v in p0.gen.state_dict().items()}
    spec = PlannerSpec("generator", checkpoint=ckpt, candidates=4, steps=2, weights=(ray_session.put(state), None),
                       weights_version=1)
    p1 = build_planner(spec)
    assert p1 is p0 and p1.weights_version == 1  # the same built planner, new weights
    assert all(torch.count_nonzero(v) == 0 for v in p1.gen.state_dict().values())
    ones = {k: torch.ones_like(v) for k, v in state.items()}
    p2 = build_planner(PlannerSpec("generator", checkpoint=ckpt, candidates=4, steps=2,
                                   weights=ray_session.put((ones, None)), weights_version=2))  # one ref per batch
    assert p2 is p0 and all(bool((v == 1).all()) for v in p2.gen.state_dict().values())


def test_killed_driver_leaves_run_marked_killed(ray_session, ds, tmp_path):
    """The driver dying mid-run: the run reads as killed, like any other command's."""
    home = ds.path.parents[2]
    env = {**os.environ, "RAD2_HOME": str(home)}
    before = set((home / "runs" / ".staging").glob("*-sim-run-*")) if (home / "runs" / ".staging").exists() else set()
    address = ray_session.get_runtime_context().gcs_address  # join this module's instance (nothing left behind)
    p = subprocess.Popen([sys.executable, "-m", "rad2cli.cli.main", "sim", "run", "--dataset", "bk", "--backend", "ray",
                          "--ray-address", address, "--workers", "1", "--batch", "1", "--record", "0", "--planner", "pdm"],
                         env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline, new = time.time() + 120, set()
        while time.time() < deadline and not new:
            new = set((home / "runs" / ".staging").glob("*-sim-run-*")) - before
            time.sleep(0.2)
        assert new, "the run did not start in time"
        time.sleep(1.0)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    from typer.testing import CliRunner

    from rad2cli.cli.main import app

    run_id = next(iter(new)).name
    res = CliRunner().invoke(app, ["runs", "ls", "--status", "killed"], env={"RAD2_HOME": str(home)})
    assert run_id in res.stdout, res.stdout


def test_unreachable_ray_address_is_refused_fast():
    import socket

    from rad2cli.backends import check_reachable

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there now
    with pytest.raises(Rad2InputError, match=f"cannot reach Ray at ray://127.0.0.1:{port}"):
        check_reachable(f"ray://127.0.0.1:{port}", timeout_s=2)
    check_reachable("auto")  # left to Ray


@pytest.mark.slow
def test_curate_same_on_local_and_ray(ray_session, tiny_chain, monkeypatch):
    """``rad2 curate --backend ray``: the same curated version (content hash: kept clips,
    subsets and the per-clip statistics) as the local backend for the same seed."""
    from rad2cli.recipes.curate import CurateConfig, ScreenConfig, curate

    monkeypatch.setenv("RAD2_HOME", str(tiny_chain["home"]))
    screen = ScreenConfig(std_threshold=0.0, rho_min=0.999, rho_max=1.001)
    kw = dict(rollouts=2, candidates=4, sample_steps=1, eval_clips=2, batch=5, record=0, screen=screen)
    _, local, table, _ = curate("tiny", tiny_chain["pretrain"], CurateConfig(**kw), name="cur-bk", seed=3)
    _, remote, table_r, _ = curate("tiny", tiny_chain["pretrain"], CurateConfig(**kw, execution=Execution("ray", workers=2)),
                                   name="cur-bk", seed=3)
    assert remote.version == local.version
    pd.testing.assert_frame_equal(table, table_r)
