"""Shared fixtures: tiny hand-built clips, isolated RAD2_HOME, the shared real-data folder."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("RERUN_STRICT", "1")

from rad2cli.data.clip import Clip, MapElement  # noqa: E402


def straight_clip(clip_id: str = "c0", steps: int = 81, speed: float = 10.0, lead_gap: float = 30.0,
                  lead_speed: float = 10.0, scenario: str = "unknown") -> Clip:
    """A straight 2-lane road along +x; the ego at `speed` from x=0, a lead `lead_gap` ahead."""
    t = np.arange(steps) * 0.1
    ego_x = speed * t
    lead_x = lead_gap + lead_speed * t
    ped_y = np.full(steps, 8.0)
    x = np.stack([ego_x, lead_x, np.full(steps, 40.0)])
    y = np.stack([np.zeros(steps), np.zeros(steps), ped_y])
    zeros = np.zeros_like(x)
    vx = np.stack([np.full(steps, speed), np.full(steps, lead_speed), np.zeros(steps)])
    length = np.stack([np.full(steps, 4.5), np.full(steps, 4.5), np.full(steps, 0.6)])
    width = np.stack([np.full(steps, 2.0), np.full(steps, 2.0), np.full(steps, 0.6)])
    valid = np.ones_like(x, dtype=bool)
    valid[2, :5] = False
    xs = np.linspace(-50, 250, 151)
    elems = (
        MapElement("lane0", "lane_center", xs, np.zeros_like(xs)),
        MapElement("lane1", "lane_center", xs, np.full_like(xs, 3.5)),
        MapElement("b0", "lane_boundary", xs, np.full_like(xs, -1.75)),
        MapElement("b1", "lane_boundary", xs, np.full_like(xs, 1.75)),
        MapElement("b2", "lane_boundary", xs, np.full_like(xs, 5.25)),
        MapElement("route", "route", xs[25:], np.zeros_like(xs[25:])),
        MapElement("road", "drivable_area", np.array([-50, 250, 250, -50.0]), np.array([-1.75, -1.75, 5.25, 5.25])),
    )
    return Clip(
        clip_id=clip_id, source="test", scenario=scenario, dt=0.1, ego_track_id="ego",
        track_ids=np.array(["ego", "lead", "ped"], dtype=object),
        kinds=np.array(["vehicle", "vehicle", "pedestrian"], dtype=object),
        x=x, y=y, yaw=zeros.copy(), vx=vx, vy=zeros.copy(), length=length, width=width, valid=valid, map=elems,
    )


@pytest.fixture
def clip_factory():
    return straight_clip


@pytest.fixture
def rad2_home(tmp_path, monkeypatch):
    monkeypatch.setenv("RAD2_HOME", str(tmp_path))
    return tmp_path


@pytest.fixture
def base_run(rad2_home):
    """An empty finished pretrain run in ``rad2_home`` (a base for ablation tests)."""
    from rad2cli.tracking.runs import start_run

    with start_run("pretrain", config={"dataset": "d@v"}) as run:
        pass
    return run.id


@pytest.fixture
def stand_in(monkeypatch):
    """``stand_in("pkg.mod.fn", fake=None, returns=None)``: a stand-in replaces ``fn`` for one
    test and the list it returns records every call as ``(*positional, keywords)`` (each
    call bound to the real ``fn``'s signature with its defaults: the positional-or-keyword
    parameters in order, then a dict of the keyword-only ones). The binding makes a CLI
    test's stand-in recipe refuse (a TypeError, exit 1) any call the real recipe would
    refuse: a renamed or missing argument. The stand-in returns ``fake(*args, **kwargs)``
    when ``fake`` is given, else ``returns``."""
    import importlib
    import inspect

    def use(target: str, fake=None, *, returns=None) -> list:
        module, name = target.rsplit(".", 1)
        signature = inspect.signature(getattr(importlib.import_module(module), name))
        seen = []

        def checked(*args, **kwargs):
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            pos = [v for k, v in bound.arguments.items()
                   if signature.parameters[k].kind is inspect.Parameter.POSITIONAL_OR_KEYWORD]
            kw = {k: v for k, v in bound.arguments.items()
                  if signature.parameters[k].kind is inspect.Parameter.KEYWORD_ONLY}
            kw.update(bound.kwargs if any(p.kind is inspect.Parameter.VAR_KEYWORD
                                          for p in signature.parameters.values()) else {})
            seen.append((*pos, kw))
            return fake(*args, **kwargs) if fake is not None else returns

        monkeypatch.setattr(target, checked)
        return seen

    return use


@pytest.fixture(scope="module")
def ray_session():
    """A local Ray instance with 2 CPUs for one test module (skipped, with the reason, when
    Ray is missing or cannot start)."""
    try:
        import ray
    except ImportError:
        pytest.skip("Ray is not installed (pip install 'rad2cli[ray]')")
    try:
        ray.init(num_cpus=2, object_store_memory=200 * 1024**2, include_dashboard=False, log_to_driver=False)
    except Exception as e:  # noqa: BLE001 - any start failure is a reason to skip, reported
        pytest.skip(f"a local Ray instance cannot start here: {e}".splitlines()[0])
    yield ray
    ray.shutdown()


def shared_data_dir() -> Path | None:
    env = os.environ.get("RAD2_SHARED_DATA")
    p = Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"
    return p if p.is_dir() else None


@pytest.fixture
def shared_data():
    p = shared_data_dir()
    if p is None:
        pytest.skip("real driving-log samples (../shared/data) are not present on this machine")
    return p


@pytest.fixture(scope="session")
def tiny_chain(tmp_path_factory):
    """A RAD2_HOME with a 24-clip synthetic dataset ``tiny`` and a tiny pretrain run on it
    (``runs`` id in the returned dict): the start of curate / rl / ablate tests."""
    import subprocess
    import sys

    home = tmp_path_factory.mktemp("chain")
    env = {**os.environ, "RAD2_HOME": str(home)}
    run = lambda *a: subprocess.run([sys.executable, "-m", "rad2cli.cli.main", *map(str, a)], env=env,  # noqa: E731
                                    capture_output=True, text=True, check=True)
    ing = run("ingest", "synthetic", "--clips", 24, "--seed", 3, "--name", "tiny", "--workers", 1)
    pre = run("pretrain", "--dataset", "tiny", "--epochs", 1, "--max-steps", 8, "--batch-size", 8, "--val-clips", 4,
              "--model", "d_model=32", "--model", "dit_layers=1", "--model", "fusion_layers=1")
    # stderr is a pipe here: progress comes as plain lines, not a Rich bar that draws nothing
    assert "] generating: 24/24" in ing.stderr, ing.stderr
    assert "epoch 0: val ADE" in pre.stderr, pre.stderr
    pre = sorted(p.name for p in (home / "runs").iterdir() if "-pretrain-" in p.name)[-1]
    return {"home": home, "dataset": "tiny", "pretrain": pre}
