"""A programming error inside a training step keeps its run: marked failed, with the last
checkpoint (only user input — ``Rad2InputError`` — removes a run that has just started)."""

from __future__ import annotations

import json

import pytest


def test_a_shape_bug_in_a_training_step_leaves_a_failed_run_with_its_checkpoint(tiny_chain, monkeypatch):
    from rad2cli.models.encoders import ModelConfig
    from rad2cli.models.generator import Generator
    from rad2cli.recipes.pretrain import PretrainConfig, pretrain
    from rad2cli.tracking.runs import list_runs

    monkeypatch.setenv("RAD2_HOME", str(tiny_chain["home"]))
    real = Generator.loss
    epochs = {"n": 0}

    def buggy(self, obs, target, *a, **k):
        if epochs["n"] >= 1:  # a shape bug that only shows in the second epoch
            return real(self, obs, target[:, :-1], *a, **k)
        return real(self, obs, target, *a, **k)

    def on_event(kind, info):
        if kind == "epoch":
            epochs["n"] += 1

    monkeypatch.setattr(Generator, "loss", buggy)
    cfg = PretrainConfig(epochs=2, batch_size=8, val_clips=4, sample_every=10,
                         model=ModelConfig(d_model=32, dit_layers=1, fusion_layers=1))
    before = {r["id"] for r in list_runs()}
    with pytest.raises(ValueError, match="target shape"):
        pretrain("tiny", cfg, seed=0, on_event=on_event)
    (run,) = [r for r in list_runs() if r["id"] not in before]
    assert run["status"] == "failed" and "ValueError" in run["error"]
    from pathlib import Path

    ck = Path(run["path"]) / "checkpoints"
    assert (ck / "last.safetensors").is_file()
    assert json.loads((Path(run["path"]) / "run.json").read_text())["status"] == "failed"
