"""Configs as files (``rad2cli.config_files``) with a flat-keyed group: the ``execution``
settings (:class:`rad2cli.backends.Execution`) are an ``[execution]`` table in a new
``config.toml`` and a nested dict in a run's record, yet a file or a record from before the
group existed (flat ``backend = ...`` keys) still reads, and ``--set backend=ray`` still sets."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import pytest

from rad2cli.backends import Execution
from rad2cli.config_files import from_dict, read_toml, replace_nested, resolve, to_toml
from rad2cli.errors import Rad2InputError
from rad2cli.overrides import apply_overrides, canonical_key, flat_keys
from rad2cli.recipes.evaluate import EvalConfig
from rad2cli.rl.config import RLConfig

OLD_RL_TOML = Path(__file__).parent / "cli" / "rl_config_flat.toml"
"""The config.toml a quick-demo rl run wrote before the group existed (flat keys; ``workers``
edited from none to 3 so the test sees a value that is not the default)."""


def test_the_group_is_an_execution_table_and_round_trips(tmp_path):
    cfg = EvalConfig(candidates=8, execution=Execution("ray", "auto", 4, "cuda:1"))
    text = to_toml(cfg)
    body = text.split("[execution]\n", 1)[1]
    assert [ln for ln in body.splitlines() if not ln.startswith("#")] == [
        'backend = "ray"', 'ray_address = "auto"', "workers = 4", 'device = "cuda:1"']
    path = tmp_path / "config.toml"
    path.write_text(text)
    assert resolve(EvalConfig, config_file=path)[0] == cfg
    assert asdict(cfg)["execution"] == {"backend": "ray", "ray_address": "auto", "workers": 4, "device": "cuda:1"}


def test_flat_keys_name_the_group_fields():
    assert flat_keys(EvalConfig) == {k: f"execution.{k}" for k in ("backend", "ray_address", "workers", "device")}
    assert canonical_key(RLConfig, "device") == "execution.device"
    assert canonical_key(RLConfig, "h_reuse") == "h_reuse"  # an own field stays itself
    cfg = apply_overrides(EvalConfig(), ["backend=ray", "execution.workers=2", "device=cuda"])
    assert cfg.execution == Execution("ray", None, 2, "cuda")
    assert replace_nested(RLConfig(), {"workers": 5, "batches": 3}).execution.workers == 5
    with pytest.raises(Rad2InputError, match="unknown key 'backnd'"):
        apply_overrides(EvalConfig(), ["backnd=ray"])
    with pytest.raises(Rad2InputError, match="--workers must be at least 1"):
        apply_overrides(EvalConfig(), ["backend=ray", "workers=0"])


@pytest.mark.slow  # 10 s
def test_an_old_flat_rl_config_toml_still_reads():
    """``rad2 rl --config runs/RUN/config.toml`` of a run made before the group: the same
    settings (execution included), the same [run] table."""
    pairs, run = read_toml(OLD_RL_TOML, RLConfig)
    assert "device=cpu" in pairs and run == {"dataset": "demo-curated@ed2417dc2348",
                                             "generator": "20261224-144506-pretrain-8a90", "seed": 0}
    cfg, _ = resolve(RLConfig, config_file=OLD_RL_TOML)
    assert cfg.execution == Execution("local", None, 3, "cpu")
    assert (cfg.batches, cfg.candidates, cfg.clips_per_batch, cfg.scorer_steps) == (2, 8, 4, 20)
    assert resolve(RLConfig, config_file=OLD_RL_TOML, sets=["workers=none"])[0] == replace_nested(
        RLConfig(), {"batches": 2, "candidates": 8, "clips_per_batch": 4, "eval_every": 2, "val_clips": 2,
                     "eval_clips": None, "scorer_clips": 8, "scorer_steps": 20})


def test_old_flat_run_records_lift_into_the_group():
    old = {"candidates": 4, "backend": "ray", "workers": 2, "device": "cpu", "dataset": "x"}
    assert from_dict(EvalConfig, old) == EvalConfig(candidates=4, execution=Execution("ray", None, 2))
    new = asdict(EvalConfig(execution=Execution(device="cuda")))
    assert from_dict(EvalConfig, new).execution.device == "cuda"
    both = {**new, "device": "cpu"}  # the group wins over a stray flat key
    assert from_dict(EvalConfig, both).execution.device == "cuda"
    with pytest.raises(Rad2InputError, match="--backend must be one of local, ray"):
        from_dict(EvalConfig, {"backend": "spark"})
