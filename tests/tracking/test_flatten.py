"""``rad2cli/tracking/flatten.py``: nested configs as flat ``a.b.c`` keys."""

from __future__ import annotations

from rad2cli.tracking.flatten import flatten


def test_nested_mappings_become_dotted_keys_in_order():
    cfg = {"model": {"dim": 64, "enc": {"layers": 2}}, "lr": 1e-3}
    flat = flatten(cfg)
    assert flat == {"model.dim": 64, "model.enc.layers": 2, "lr": 1e-3}
    assert list(flat) == ["model.dim", "model.enc.layers", "lr"]


def test_lists_none_and_empty_dicts_are_kept_as_values():
    assert flatten({"a": [1, {"x": 1}], "b": None, "c": {}}) == {"a": [1, {"x": 1}], "b": None, "c": {}}


def test_separator_prefix_and_non_string_keys():
    assert flatten({"a": {1: "x"}}, sep="/") == {"a/1": "x"}
    assert flatten({"a": 1}, prefix="run") == {"run.a": 1}
    assert flatten({}) == {}
