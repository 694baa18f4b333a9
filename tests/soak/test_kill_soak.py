"""A short kill -9 soak (``benchmarks/crash_soak.py`` runs the long one): ingest, pretrain
and curate killed at seeded moments leave nothing corrupt, a killed pretrain resumes to the
uninterrupted run's weights and metrics, and ingest's pool workers die with their parent."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

if not sys.platform.startswith("linux"):
    pytest.skip("the soak reads /proc and relies on PR_SET_PDEATHSIG (Linux only)", allow_module_level=True)

_spec = importlib.util.spec_from_file_location(
    "crash_soak", Path(__file__).resolve().parents[2] / "benchmarks" / "crash_soak.py")
crash_soak = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("crash_soak", crash_soak)  # dataclasses look their module up
_spec.loader.exec_module(crash_soak)


def test_ingest_workers_die_with_their_killed_parent(tmp_path, monkeypatch):
    """SIGKILL of ``rad2 ingest synthetic --workers 2`` while its two workers run: no process
    of its group is left alive (before the fix both workers stayed, orphaned)."""
    monkeypatch.setenv("RAD2_HOME", str(tmp_path))
    s = crash_soak.Soak(tmp_path)
    argv = ["ingest", "synthetic", "--clips", "2000", "--seed", "1", "--name", "big", "--workers", "2"]
    p = subprocess.Popen([sys.executable, "-m", "rad2cli.cli.main", *argv], env=s.env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        end = time.monotonic() + 60
        while len(crash_soak._group_members(p.pid)) < 3 and p.poll() is None and time.monotonic() < end:
            time.sleep(0.05)
        assert len(crash_soak._group_members(p.pid)) == 3, "the two workers never started"
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        left = crash_soak._wait_group_empty(p.pid, 5.0)
    finally:
        for pid in crash_soak._group_members(p.pid):
            os.kill(pid, signal.SIGKILL)
    assert left == []
    assert s.check_all() == []  # the killed ingest run reads as killed, no dataset half-written
    assert not (tmp_path / "datasets" / "big").exists()


@pytest.mark.slow
def test_short_kill_soak(tmp_path, monkeypatch):
    monkeypatch.setenv("RAD2_HOME", str(tmp_path))
    # pretrain between checkpoints, curate mid-way (a killed ingest: the test above)
    stats = crash_soak.soak(tmp_path, kills=2, seed=1, stages=("pretrain", "curate"), log=print, at=[0.75, 0.6])
    assert sum(v.kills for v in stats.values()) == 2
    for stage, v in stats.items():
        assert v.corrupt == 0 and v.orphans == 0, (stage, v.problems)
        assert v.problems == [], (stage, v.problems)
    pre = stats["pretrain"]
    assert pre.resumed_ok == pre.resumed


def test_pretrain_killed_after_its_last_checkpoint_is_not_resumed_empty(rad2_home):
    """A run stopped after its last epoch's checkpoint (before it was marked finished) has
    nothing left to train: ``--resume`` refuses with one line and leaves no run, instead of
    a "finished" run without weights."""
    from rad2cli.errors import Rad2InputError
    from rad2cli.recipes.ingest import ingest_synthetic
    from rad2cli.models.encoders import ModelConfig
    from rad2cli.recipes.pretrain import PretrainConfig, pretrain
    from rad2cli.tracking.runs import list_runs

    class Killed(Exception):
        pass

    def kill_after_last_epoch(kind, info):
        if kind == "epoch" and info["epoch"] == 0:
            raise Killed

    ds, _ = ingest_synthetic("tiny", 4, 1, workers=1)
    model = ModelConfig(d_model=32, num_heads=2, dit_layers=1, bev_stem_channels=(8, 16), il_draws_per_scene=2)
    cfg = PretrainConfig(epochs=1, batch_size=4, sample_every=25, val_samples=6, val_candidates=2, chunk_clips=2,
                         val_clips=1, model=model, max_steps=2)
    with pytest.raises(Killed):
        pretrain(ds.ref, cfg, seed=3, on_event=kill_after_last_epoch)
    (killed,) = list_runs(command="pretrain")
    assert (Path(killed["path"]) / "checkpoints" / "last.safetensors").is_file()
    with pytest.raises(Rad2InputError, match="nothing to resume"):
        pretrain(None, resume=killed["id"], seed=None)
    assert [r["id"] for r in list_runs(command="pretrain")] == [killed["id"]]
