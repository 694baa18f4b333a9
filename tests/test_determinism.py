"""Same seed, same results (CPU), whatever the batch size and the worker chunking.

One test per stage; two are covered elsewhere and not repeated here:

- curate: ``tests/recipes/test_curate.py::test_tiny_curate_end_to_end`` runs the same curation twice
  and asserts the same dataset version;
- resumed runs: ``tests/recipes/test_pretrain.py::test_resumed_run_matches_an_uninterrupted_one`` and
  ``tests/rl/test_train.py::test_rl_end_to_end_and_resume_is_exact`` (cut and resumed equals
  uninterrupted, bit-exact).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app

runner = CliRunner()


def test_ingest_same_version_with_one_or_two_workers(rad2_home):
    """The pool (2 workers, chunks of 16) yields the clips of the serial generator in order:
    the same version hash, and ``verify`` recomputes it from the files."""
    from rad2cli.recipes.ingest import ingest_synthetic

    one, _ = ingest_synthetic("w1", 20, 3, workers=1)
    two, _ = ingest_synthetic("w2", 20, 3, workers=2)
    assert one.version == two.version and one.manifest["table_hashes"] == two.manifest["table_hashes"]
    two.verify()
    other, _ = ingest_synthetic("w3", 20, 4, workers=2)
    assert other.version != one.version


def test_verify_names_a_table_that_changed(rad2_home):
    """``Dataset.verify`` fails on a table rewritten with one value changed."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from rad2cli.errors import Rad2InputError
    from rad2cli.recipes.ingest import ingest_synthetic

    ds, _ = ingest_synthetic("v", 4, 1, workers=1)
    ds.verify()
    p = ds.path / "tracks.parquet"
    t = pq.read_table(p)
    x = t["x"].to_numpy().copy()
    x[0] += 1.0
    t = t.set_column(t.schema.get_field_index("x"), "x", pc.cast(x, t.schema.field("x").type))
    pq.write_table(t, p, row_group_size=pq.ParquetFile(ds.path / "clips.parquet").metadata.num_rows)
    from rad2cli.data.store import Dataset

    with pytest.raises(Rad2InputError, match="tracks table does not match its hash"):
        Dataset(ds.path).verify()


def test_two_pretrain_runs_have_the_same_losses(rad2_home):
    """Two fresh runs, same seed: the same train/val losses at every step and the same weights."""
    from safetensors.numpy import load_file

    from rad2cli.recipes.ingest import ingest_synthetic
    from rad2cli.models.encoders import ModelConfig
    from rad2cli.recipes.pretrain import PretrainConfig, pretrain
    from rad2cli.tracking.runs import read_metrics

    ds, _ = ingest_synthetic("tiny", 4, 1, workers=1)
    model = ModelConfig(d_model=32, num_heads=2, dit_layers=1, bev_stem_channels=(8, 16), il_draws_per_scene=2)
    cfg = PretrainConfig(epochs=1, batch_size=4, sample_every=25, val_samples=6, val_candidates=2, chunk_clips=2,
                         val_clips=1, model=model, max_steps=4)
    a, b = pretrain(ds.ref, cfg, seed=3), pretrain(ds.ref, cfg, seed=3)

    def losses(run):
        m = read_metrics(rad2_home / "runs" / run)
        return m[m["name"].str.startswith(("train/loss", "val/"))].reset_index(drop=True)

    la, lb = losses(a), losses(b)
    assert len(la) >= 4
    pd.testing.assert_frame_equal(la, lb)
    wa = load_file(str(rad2_home / "runs" / a / "checkpoints" / "last.safetensors"))
    wb = load_file(str(rad2_home / "runs" / b / "checkpoints" / "last.safetensors"))
    for k in wa:
        np.testing.assert_array_equal(wa[k], wb[k], err_msg=k)


def _closed_loop(home, pre, batch: int, monkeypatch) -> pd.DataFrame:
    from rad2cli.tracking.runs import list_runs

    monkeypatch.setenv("RAD2_HOME", str(home))
    res = runner.invoke(app, ["eval", pre, "--clips", "5", "-M", "4", "-K", "2", "--baseline", "constant_velocity",
                              "--record", "0", "--batch", str(batch), "--seed", "1"])
    assert res.exit_code == 0, res.output
    run = list_runs(command="eval")[-1]
    return pd.read_parquet(f"{run['path']}/results/closed_loop.parquet")


def test_eval_closed_loop_table_same_for_batch_3_and_16(tiny_chain, monkeypatch):
    """``rad2 eval --batch 3`` and ``--batch 16`` (5 clips: chunks of 3 + 2, or one of 5): the same
    closed-loop table, every column."""
    a = _closed_loop(tiny_chain["home"], tiny_chain["pretrain"], 3, monkeypatch)
    b = _closed_loop(tiny_chain["home"], tiny_chain["pretrain"], 16, monkeypatch)
    drop = [c for c in a.columns if "time" in c or c.endswith("_per_s")]
    assert len(a) >= 2
    pd.testing.assert_frame_equal(a.drop(columns=drop), b.drop(columns=drop))


def test_two_rl_runs_end_with_the_same_weights(tiny_chain, monkeypatch, tmp_path):
    """Two fresh one-batch RL runs, same seed: bit-identical generator and discriminator."""
    import shutil

    import torch
    from safetensors.torch import load_file

    home = tmp_path / "home"
    shutil.copytree(tiny_chain["home"], home)
    monkeypatch.setenv("RAD2_HOME", str(home))
    res = runner.invoke(app, ["curate", "--dataset", "tiny", "--generator", tiny_chain["pretrain"], "--rollouts", "2",
                              "-M", "4", "-K", "1", "--eval-clips", "2", "--std-threshold", "0", "--rho-min", "0.999",
                              "--rho-max", "1.001", "--name", "detcur"])
    assert res.exit_code == 0, res.output
    args = ["rl", "--dataset", "detcur", "--generator", tiny_chain["pretrain"], "--group-size", "2", "-M", "4",
            "-K", "1", "--clips-per-batch", "2", "--val-clips", "1", "--eval-every", "1", "--disc-steps", "1",
            "--no-baselines", "--filter-std", "0", "--batches", "1", "--seed", "5", "--scorer-steps", "3", "--scorer-clips", "2"]
    runs = []
    for _ in range(2):
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
        runs.append(sorted(p for p in (home / "runs").iterdir() if "-rl-" in p.name)[-1])
    assert runs[0] != runs[1]
    for f in ("generator_last.safetensors", "discriminator_last.safetensors"):
        a, b = (load_file(str(r / "checkpoints" / f)) for r in runs)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), f
    ea, eb = (pd.read_parquet(r / "results" / "closed_loop.parquet") for r in runs)
    drop = [c for c in ea.columns if "time" in c or c.endswith("_per_s")]
    pd.testing.assert_frame_equal(ea.drop(columns=drop), eb.drop(columns=drop))
