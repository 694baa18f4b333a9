"""``rad2cli/rl/data.py``: a curated dataset's subsets split into train / validation / eval per
objective (a seeded third of the train clips at most ``val_clips`` held out), on a stand-in
dataset; a dataset without curated subsets or without enough clips is one line naming it."""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.rl.data import load_rl_data


@dataclass(frozen=True)
class _Cfg:
    val_clips: int = 24
    eval_clips: int | None = None


class _Dataset:
    ref = "cur@v1"

    def __init__(self, subsets):
        self.subsets = subsets
        self.asked = None

    def clips(self, ids):
        self.asked = list(ids)
        return [SimpleNamespace(clip_id=c) for c in ids]


def _subsets(n_train=9, n_eval=5):
    return {f"{o}/{s}": [f"{o[0]}{s[0]}{i:02d}" for i in range(n)]
            for o in ("safety", "efficiency") for s, n in (("train", n_train), ("eval", n_eval))}


@pytest.fixture
def dataset(monkeypatch):
    def use(subsets):
        ds = _Dataset(subsets)
        monkeypatch.setattr("rad2cli.data.store.open_dataset", lambda ref: ds)
        return ds
    return use


def test_a_third_of_the_train_clips_at_most_val_clips_is_held_out(dataset):
    ds = dataset(_subsets(n_train=9))
    _, out = load_rl_data("cur", _Cfg(val_clips=24), seed=0)
    for o in ("safety", "efficiency"):
        assert len(out[f"{o}/val"]) == 3 and len(out[f"{o}/train"]) == 6  # 9 // 3
        assert sorted(out[f"{o}/val"] + out[f"{o}/train"]) == ds.subsets[f"{o}/train"]
        assert out[f"{o}/eval"] == ds.subsets[f"{o}/eval"]
        assert out[f"{o}/val"] == sorted(out[f"{o}/val"]) and out[f"{o}/train"] == sorted(out[f"{o}/train"])
    _, two = load_rl_data("cur", _Cfg(val_clips=2), seed=0)
    assert len(two["safety/val"]) == 2 and len(two["safety/train"]) == 7
    # every clip named once, loaded once
    assert sorted(out["clips"]) == ds.asked == sorted(c for k, v in ds.subsets.items() for c in v)


def test_the_split_is_seeded(dataset):
    dataset(_subsets(n_train=30))
    a = load_rl_data("cur", _Cfg(val_clips=10), seed=1)[1]
    b = load_rl_data("cur", _Cfg(val_clips=10), seed=1)[1]
    c = load_rl_data("cur", _Cfg(val_clips=10), seed=2)[1]
    assert a["safety/val"] == b["safety/val"] and a["safety/val"] != c["safety/val"]


def test_eval_clips_cuts_a_seeded_sample(dataset):
    ds = dataset(_subsets(n_eval=10))
    out = load_rl_data("cur", _Cfg(eval_clips=4), seed=0)[1]
    assert len(out["safety/eval"]) == 4 and set(out["safety/eval"]) <= set(ds.subsets["safety/eval"])
    assert out["safety/eval"] == load_rl_data("cur", _Cfg(eval_clips=4), seed=0)[1]["safety/eval"]
    assert len(load_rl_data("cur", _Cfg(eval_clips=40), seed=0)[1]["safety/eval"]) == 10  # fewer: all of them


@pytest.mark.parametrize("change,needle", [
    (lambda s: s.pop("efficiency/eval"), "has no curated subsets"),
    (lambda s: s.update({"safety/train": [], "efficiency/train": []}), "has no train clips"),
    (lambda s: s.update({"safety/train": ["a", "b"], "efficiency/train": ["c"]}), "too few train clips"),
    (lambda s: s.update({"safety/eval": [], "efficiency/eval": []}), "has no eval clips"),
])
def test_unusable_datasets_are_one_line_naming_the_dataset(dataset, change, needle):
    subs = _subsets()
    change(subs)
    dataset(subs)
    with pytest.raises(Rad2InputError, match=needle) as e:
        load_rl_data("cur", _Cfg(), seed=0)
    assert "dataset cur@v1" in str(e.value) and e.value.field == "dataset"
