"""Pretraining helpers: the held-out split, the schedule, model overrides."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.recipes.pretrain import PretrainConfig, _lr, model_config, split_clips


def test_split_is_seeded_and_disjoint():
    ids = [f"c{i}" for i in range(20)]
    tr, va = split_clips(ids, PretrainConfig(val_fraction=0.25), seed=1)
    assert len(va) == 5 and not set(tr) & set(va) and sorted(tr + va) == sorted(ids)
    assert split_clips(ids, PretrainConfig(val_fraction=0.25), seed=1) == (tr, va)
    assert split_clips(ids, PretrainConfig(val_fraction=0.25), seed=2)[1] != va
    assert len(split_clips(ids, PretrainConfig(val_clips=3), seed=1)[1]) == 3
    assert split_clips(["only"], PretrainConfig(), seed=0) == (["only"], ["only"])


def test_schedule_warms_up_then_decays():
    total, peak = 1000, 1e-3
    assert _lr(0, total, peak) == pytest.approx(peak / 100)
    assert _lr(99, total, peak) == pytest.approx(peak)
    assert _lr(total, total, peak) == pytest.approx(0.05 * peak)
    assert _lr(500, total, peak) < _lr(200, total, peak)


def test_model_overrides():
    m = model_config(["d_model=64", "dit_layers=2", "bev_stem_channels=16,32"])
    assert (m.d_model, m.dit_layers, m.bev_stem_channels) == (64, 2, (16, 32))
    with pytest.raises(Rad2InputError, match="KEY=VALUE"):
        model_config(["width=3"])
    with pytest.raises(Rad2InputError, match="field d_model"):
        model_config(["d_model=big"])
    with pytest.raises(Rad2InputError, match="divisible"):
        model_config(["d_model=66"])


def _run_info(cfg: PretrainConfig, run_id: str = "r1") -> dict:
    from dataclasses import asdict

    return {"id": run_id, "command": "pretrain", "seed": 0, "config": {"dataset": "d@v", **asdict(cfg)}}


def test_resume_keeps_the_parent_settings_unless_overridden():
    from rad2cli.models.encoders import ModelConfig
    from rad2cli.recipes.pretrain import resume_config
    from rad2cli.engine.samples import AugmentConfig

    parent = PretrainConfig(epochs=2, batch_size=16, lr=3e-4, sample_every=7, augment=AugmentConfig(prob=0.2),
                            model=ModelConfig(d_model=64, bev_stem_channels=(16, 32)))
    info = _run_info(parent)
    # what the CLI passes when only --resume is given: every option None
    kept = resume_config(info, {"epochs": None, "batch_size": None, "lr": None, "max_steps": None, "model": None})
    assert kept == parent  # not the defaults (8 epochs, batch 64, lr 1e-3)
    over = resume_config(info, {"epochs": 5, "lr": 1e-4})
    assert (over.epochs, over.lr, over.batch_size, over.sample_every) == (5, 1e-4, 16, 7)
    assert over.augment.prob == 0.2 and over.model == parent.model
    assert resume_config(info, {"model": parent.model}) == parent  # the same model may be given
    with pytest.raises(Rad2InputError, match="--model cannot change"):
        resume_config(info, {"model": ModelConfig(d_model=32)})
    with pytest.raises(Rad2InputError, match="not pretrain"):
        resume_config({**info, "command": "eval"})


class _Killed(Exception):
    """Stands in for SIGKILL right after a checkpoint."""


def _tiny_cfg(**kw) -> PretrainConfig:
    from rad2cli.models.encoders import ModelConfig

    model = ModelConfig(d_model=32, num_heads=2, dit_layers=1, bev_stem_channels=(8, 16), il_draws_per_scene=2)
    return PretrainConfig(epochs=2, batch_size=4, sample_every=25, val_samples=6, val_candidates=2, chunk_clips=2,
                          val_clips=1, model=model, **kw)


def test_resumed_run_matches_an_uninterrupted_one(rad2_home):
    """Killed after epoch 1 of 2, then resumed with only the run id: the same final weights
    and the same epoch-2 losses as a run that was never interrupted (bit-exact on CPU), even
    when last.safetensors was overwritten after the training state (a torn checkpoint)."""
    from safetensors.numpy import load_file

    from rad2cli.recipes.ingest import ingest_synthetic
    from rad2cli.recipes.pretrain import pretrain
    from rad2cli.tracking.runs import find_run, list_runs, read_metrics

    ds, _ = ingest_synthetic("tiny", 4, 1, workers=1)
    cfg = _tiny_cfg()
    whole = pretrain(ds.ref, cfg, seed=3)

    def kill_after_first_epoch(kind, info):
        if kind == "epoch":
            raise _Killed

    with pytest.raises(_Killed):
        pretrain(ds.ref, cfg, seed=3, on_event=kill_after_first_epoch)
    killed = [r for r in list_runs(command="pretrain") if r["id"] != whole][0]
    assert killed["status"] == "failed"
    # a kill between the two checkpoint files: last.safetensors newer than the training state
    from safetensors import safe_open
    from safetensors.torch import save_file

    last = rad2_home / "runs" / killed["id"] / "checkpoints" / "last.safetensors"
    with safe_open(str(last), "pt") as f:
        meta, torn = f.metadata(), {k: f.get_tensor(k) + 1.0 for k in f.keys()}
    save_file(torn, str(last), metadata=meta)
    resumed = pretrain(None, resume=killed["id"], seed=None)
    info = find_run(resumed)
    assert info["config"]["epochs"] == 2 and info["config"]["batch_size"] == 4  # the parent's, not the defaults
    assert info["seed"] == 3 and info["parents"]["runs"] == [killed["id"]]
    a = load_file(str(rad2_home / "runs" / whole / "checkpoints" / "last.safetensors"))
    b = load_file(str(rad2_home / "runs" / resumed / "checkpoints" / "last.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    ma, mb = read_metrics(rad2_home / "runs" / whole), read_metrics(rad2_home / "runs" / resumed)
    la = ma[ma["name"] == "train/loss"].set_index("step")["value"]
    lb = mb[mb["name"] == "train/loss"].set_index("step")["value"]
    assert len(lb) > 0 and lb.index.min() > 1
    np.testing.assert_array_equal(la.loc[lb.index].to_numpy(), lb.to_numpy())
    va = ma[ma["name"] == "val/ade"]["value"].to_numpy()
    vb = mb[mb["name"] == "val/ade"]["value"].to_numpy()
    assert vb[-1] == va[-1]


def test_truncated_sampler_from_pretrain_to_eval_on_the_cli(rad2_home):
    """``rad2 pretrain --sampler truncated`` on a tiny budget fits anchors (stored in the
    checkpoint), then ``rad2 eval --sampler truncated`` runs; the wrong sampler either way
    is one line, exit 2, and leaves no run behind."""
    import json

    from safetensors import safe_open
    from typer.testing import CliRunner

    from rad2cli.cli.main import app
    from rad2cli.recipes.ingest import ingest_synthetic
    from rad2cli.models.checkpoint import checkpoint_extra, load_generator

    runner = CliRunner()
    rad2 = lambda *a: runner.invoke(app, [str(x) for x in a])  # noqa: E731
    ds, _ = ingest_synthetic("tiny", 4, 1, workers=1)
    tiny = ["--model", "d_model=32", "--model", "num_heads=2", "--model", "dit_layers=1",
            "--model", "bev_stem_channels=8,16", "--model", "num_anchors=4"]
    common = ["--dataset", ds.ref, "--epochs", 1, "--max-steps", 2, "--batch-size", 4, "--val-clips", 1,
              "--sample-every", 25, *tiny]
    seen: set[str] = set()

    def new_run(kind):  # run ids can share a second's timestamp: the one not seen before, not the last sorted
        (p,) = [p for p in (rad2_home / "runs").glob(f"*-{kind}-*") if p.name not in seen]
        seen.add(p.name)
        return p

    res = rad2("pretrain", *common, "--sampler", "truncated")
    assert res.exit_code == 0, res.output
    pre = new_run("pretrain")
    ck = pre / "checkpoints" / "last.safetensors"
    with safe_open(str(ck), "pt") as f:
        anchors = f.get_tensor("anchors")
        cfg = json.loads(f.metadata()["rad2.configs"])["model"]
    assert anchors.shape == (4, 8, 2) and anchors.abs().sum() > 0
    assert (cfg["sampler"], cfg["num_anchors"], cfg["trunc_step"]) == ("truncated", 4, 10)
    extra = checkpoint_extra(ck)["anchors"]
    assert extra["samples"] > 4 and extra["space"] == "normalised residual"
    assert json.loads((pre / "run.json").read_text())["config"]["model"]["sampler"] == "truncated"
    assert load_generator(ck).anchors.equal(anchors)
    res = rad2("eval", pre.name, "--clips", 1, "-M", 6, "--sampler", "truncated", "--baseline", "constant_velocity",
               "--record", 0)
    assert res.exit_code == 0, res.output
    assert "generator best-of-6" in res.stdout
    ev = new_run("eval")
    assert json.loads((ev / "run.json").read_text())["config"]["sampler"] == "truncated"

    res = rad2("pretrain", *common)  # the default: DDIM, no anchors
    assert res.exit_code == 0, res.output
    ddim = new_run("pretrain")
    with safe_open(str(ddim / "checkpoints" / "last.safetensors"), "pt") as f:
        assert "anchors" not in f.keys()
    before = sorted(p.name for p in (rad2_home / "runs").iterdir())
    for run, sampler, needle in ((ddim.name, "truncated", "without anchors"), (pre.name, "ddim", "truncated sampler"),
                                 (pre.name, "ddpm", "must be one of")):
        res = rad2("eval", run, "--clips", 1, "--sampler", sampler)
        lines = [line for line in res.stderr.splitlines() if line.strip()]
        assert res.exit_code == 2 and len(lines) == 1 and needle in lines[0] and "field sampler" in lines[0], res.output
    res = rad2("curate", "--dataset", ds.ref, "--generator", ddim.name, "--sampler", "truncated")
    assert res.exit_code == 2 and "without anchors" in res.stderr and "field sampler" in res.stderr
    res = rad2("pretrain", *common, "--sampler", "ddim", "--model", "sampler=truncated")
    assert res.exit_code == 2 and "contradicts" in res.stderr
    assert sorted(p.name for p in (rad2_home / "runs").iterdir()) == before


def test_anchors_are_fitted_to_the_expert_futures_with_a_seed(rad2_home):
    """fit_generator_anchors: residuals of the logged futures (no rasters), K-means seeded:
    the same seed gives the same anchors, and a single-anchor fit is the mean residual."""
    import torch

    from rad2cli.data.store import open_dataset
    from rad2cli.recipes.ingest import ingest_synthetic
    from rad2cli.models.encoders import ModelConfig
    from rad2cli.models.generator import Generator
    from rad2cli.recipes.pretrain import expert_residuals, fit_generator_anchors
    from rad2cli.engine.samples import SampleSource

    ds, _ = ingest_synthetic("tiny", 3, 1, workers=1)
    d = open_dataset(ds.ref)
    src = SampleSource(d.clips, d.clip_ids, 10, chunk_clips=2)
    small = dict(d_model=32, num_heads=2, dit_layers=1, bev_stem_channels=(8, 16), sampler="truncated")
    gen = Generator(ModelConfig(num_anchors=5, **small))
    z0, mask = expert_residuals(gen, src, 10_000, seed=0)
    assert z0.shape == (len(src), gen.num_waypoints, 2) and mask.shape == z0.shape[:2] and mask.any()
    info = fit_generator_anchors(gen, src, 10_000, seed=0)
    first = gen.anchors.clone()
    fit_generator_anchors(gen, src, 10_000, seed=0)
    assert torch.equal(gen.anchors, first) and info["samples"] == len(src)
    one = Generator(ModelConfig(num_anchors=1, **small))
    fit_generator_anchors(one, src, 10_000, seed=0)
    torch.testing.assert_close(one.anchors[0], (z0 * mask[..., None]).mean(0), atol=1e-5, rtol=0)
    assert fit_generator_anchors(one, src, 4, seed=0)["samples"] == 4  # a seeded subset


def test_a_pretrain_run_saves_its_config_and_re_runs_from_it(rad2_home):
    """config.toml holds the resolved PretrainConfig (the model and augmentation as tables)
    and the run's dataset and seed; ``rad2 pretrain --config`` trains the same weights;
    --set and named options win over the file; --model is --set model.KEY."""
    import json

    from safetensors.numpy import load_file
    from typer.testing import CliRunner

    from rad2cli.cli.main import app
    from rad2cli.recipes.ingest import ingest_synthetic

    runner = CliRunner()
    ds, _ = ingest_synthetic("tiny", 4, 1, workers=1)
    seen: set[str] = set()

    def new_run(*args):
        res = runner.invoke(app, ["pretrain", *map(str, args)])
        assert res.exit_code == 0, res.output
        (p,) = [p for p in (rad2_home / "runs").glob("*-pretrain-*") if p.name not in seen]
        seen.add(p.name)
        return p

    first = new_run("--dataset", ds.ref, "--epochs", 1, "--max-steps", 2, "--batch-size", 4, "--val-clips", 1,
                    "--sample-every", 25, "--seed", 5, "--model", "d_model=32", "--model", "num_heads=2",
                    "--set", "model.dit_layers=1", "--set", "model.bev_stem_channels=8,16", "--set", "augment.prob=0.3",
                    "--set", "val_samples=4")
    text = (first / "config.toml").read_text()
    assert "\n[model]\n" in text and "d_model = 32" in text and "bev_stem_channels = [8, 16]" in text
    assert "\n[augment]\n" in text and "prob = 0.3" in text and f'dataset = "{ds.ref}"' in text and "seed = 5" in text
    second = new_run("--config", first / "config.toml")
    a, b = (json.loads((p / "run.json").read_text()) for p in (first, second))
    assert a["config"] == b["config"] and b["seed"] == 5
    wa, wb = (load_file(str(p / "checkpoints" / "last.safetensors")) for p in (first, second))
    assert wa.keys() == wb.keys()
    for k in wa:
        np.testing.assert_array_equal(wa[k], wb[k], err_msg=k)
    third = new_run("--config", first / "config.toml", "--set", "lr=5e-4", "--set", "model.d_model=48",
                    "--model", "d_model=64", "--lr", "2e-4")
    c = json.loads((third / "run.json").read_text())["config"]
    assert c["lr"] == 2e-4 and c["model"]["d_model"] == 64 and c["model"]["dit_layers"] == 1
    assert c["augment"]["prob"] == 0.3
    bad = rad2_home / "bad.toml"
    bad.write_text("[model]\nwidth = 3\n")
    res = runner.invoke(app, ["pretrain", "--config", str(bad)])
    assert res.exit_code == 2 and "model.width" in res.stderr and "bad.toml" in res.stderr


def test_resume_merges_a_file_and_sets_over_the_parent_settings(tmp_path):
    from rad2cli.config_files import write_toml
    from rad2cli.models.encoders import ModelConfig
    from rad2cli.recipes.pretrain import resume_config

    parent = PretrainConfig(epochs=2, batch_size=16, model=ModelConfig(d_model=64))
    info = _run_info(parent)
    f = tmp_path / "c.toml"
    write_toml(f, PretrainConfig(epochs=3, batch_size=16, model=ModelConfig(d_model=64)))
    got = resume_config(info, {"lr": 1e-4}, config_file=f, sets=["epochs=6", "model.d_model=64"])
    assert (got.epochs, got.lr, got.batch_size, got.model) == (6, 1e-4, 16, parent.model)
    with pytest.raises(Rad2InputError, match="--model cannot change"):
        resume_config(info, sets=["model.dit_layers=2"])
