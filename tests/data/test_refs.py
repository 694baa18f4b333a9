"""Dataset references (``data/refs``): ``NAME[@VERSION][:SUBSET]`` parsed and checked,
versions listed oldest first, every dataset listed, a reference opened by name, version
prefix and subset, and links out of the datasets folder refused."""

from __future__ import annotations

import os

import pytest

from rad2cli.data.refs import (
    DatasetRef,
    list_datasets,
    list_versions,
    open_dataset,
    parse_ref,
)
from rad2cli.data.write import write_dataset
from rad2cli.errors import Rad2InputError


def test_parse_ref_known_answers():
    assert parse_ref("demo") == DatasetRef("demo", None, None)
    assert parse_ref("demo@1a2b") == DatasetRef("demo", "1a2b", None)
    assert parse_ref("demo:safety/eval") == DatasetRef("demo", None, "safety/eval")
    assert parse_ref("demo@1a2b:eval") == DatasetRef("demo", "1a2b", "eval")
    for bad, match in (("a/b", "invalid dataset name"), ("demo@../x", "invalid dataset version"),
                       ("demo:Safety", "invalid subset name"), ("demo:a/b/c", "invalid subset name")):
        with pytest.raises(Rad2InputError, match=match):
            parse_ref(bad)


def _versions(tmp_path, clip_factory):
    old = write_dataset("d", [clip_factory("a")], source="t", root=tmp_path, subsets={"safety/eval": ["a"]})
    new = write_dataset("d", [clip_factory("a"), clip_factory("b")], source="t", root=tmp_path)
    os.utime(old.path / "manifest.json", (1, 1))  # oldest by its manifest's time, whatever the names
    return old, new


def test_versions_are_listed_oldest_first_and_opened_by_prefix(tmp_path, clip_factory):
    old, new = _versions(tmp_path, clip_factory)
    assert list_versions("d", tmp_path) == [old.path, new.path] and list_versions("nope", tmp_path) == []
    assert [ds.version for ds in list_datasets(tmp_path)] == [old.version, new.version]
    assert open_dataset("d", tmp_path).version == new.version
    assert open_dataset(f"d@{old.version[:4]}", tmp_path).version == old.version
    sub = open_dataset(f"d@{old.version}:safety", tmp_path)
    assert sub.clip_ids == ["a"] and sub.ref == f"d@{old.version}:safety"
    with pytest.raises(Rad2InputError, match="no version"):
        open_dataset("d@ffffffffffff", tmp_path)
    (tmp_path / "d" / "0abc").mkdir()
    (tmp_path / "d" / "0abd").mkdir()
    for v in ("0abc", "0abd"):  # two more versions sharing the prefix "0ab"
        (tmp_path / "d" / v / "manifest.json").write_text((new.path / "manifest.json").read_text())
    with pytest.raises(Rad2InputError, match="several version"):
        open_dataset("d@0ab", tmp_path)


def test_bad_names_and_refs(tmp_path, clip_factory):
    for name in ("../x", "a/b", "..", ""):
        with pytest.raises(Rad2InputError, match="invalid dataset name"):
            write_dataset(name, [clip_factory()], source="test", root=tmp_path)
    with pytest.raises(Rad2InputError, match="unknown dataset"):
        open_dataset("nope", tmp_path)


def test_links_out_of_the_datasets_folder_are_refused(tmp_path, clip_factory):
    outside = tmp_path / "outside"
    write_dataset("real", [clip_factory("a")], source="t", root=outside)
    root = tmp_path / "datasets"
    write_dataset("d", [clip_factory("a")], source="t", root=root)
    (root / "sneaky").symlink_to(outside / "real")
    assert [ds.name for ds in list_datasets(root)] == ["d"]  # not listed
    with pytest.raises(Rad2InputError):
        open_dataset("sneaky", root)
