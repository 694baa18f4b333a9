"""Pretraining helpers: the held-out split, the schedule, model overrides."""

from __future__ import annotations

import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.pretrain import PretrainConfig, _lr, model_config, split_clips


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
