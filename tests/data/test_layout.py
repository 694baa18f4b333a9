"""What a version folder holds (``data/layout``): subset names, the clip tables a manifest
records (``signals`` only where hashed), the content hash over row groups (an optional
table's empty groups add nothing), and the manifest's fields checked with their types."""

from __future__ import annotations

import hashlib

import pyarrow as pa
import pytest

from rad2cli.data.layout import (
    MANIFEST,
    OPTIONAL_TABLES,
    SUBSETS,
    TABLES,
    check_manifest,
    check_subset_name,
    clip_tables,
    hash_group,
    hash_table,
)
from rad2cli.errors import Rad2InputError


def test_names_of_the_files():
    assert (TABLES, OPTIONAL_TABLES, MANIFEST, SUBSETS) == (("clips", "tracks", "map"), ("signals",), "manifest.json",
                                                            "subsets.json")


@pytest.mark.parametrize("name", ["safety", "safety/eval", "a", "x_1-2/y"])
def test_good_subset_names(name):
    assert check_subset_name(name) == name


@pytest.mark.parametrize("name", ["", "Safety", "a/b/c", "/eval", "safety/", "1st", "a" * 33, "a b"])
def test_bad_subset_names(name):
    with pytest.raises(Rad2InputError, match="invalid subset name") as e:
        check_subset_name(name)
    assert e.value.field == "subset"


def test_clip_tables_of_a_manifest():
    assert clip_tables({}) == TABLES
    assert clip_tables({"table_hashes": {"clips": "x", "signals": "y"}}) == TABLES + ("signals",)
    assert clip_tables({"table_hashes": {"curation": "z"}}) == TABLES  # extra tables are not clip tables


def _digest(fn, *args) -> str:
    h = hashlib.sha256()
    fn(h, *args)
    return h.hexdigest()


def test_hash_group_skips_only_an_optional_tables_empty_groups():
    empty = pa.table({"x": pa.array([], pa.int64())})
    one = pa.table({"x": [1]})
    assert _digest(hash_group, "signals", empty) == hashlib.sha256().hexdigest()
    assert _digest(hash_group, "tracks", empty) == _digest(hash_table, empty) != hashlib.sha256().hexdigest()
    assert _digest(hash_group, "signals", one) == _digest(hash_table, one)
    assert _digest(hash_table, one) != _digest(hash_table, pa.table({"x": [2]}))
    assert _digest(hash_table, one) == _digest(hash_table, pa.table({"x": [1]}))  # by value, not identity


def _manifest(**change) -> dict:
    m = {"name": "d", "version": "abc", "schema_version": 1, "row_counts": {"clips": 1, "tracks": 5, "map": 2},
         "source": {"name": "t", "params": {}}, "created": "2026-01-01T00:00:00Z"}
    m.update(change)
    return {k: v for k, v in m.items() if v is not ...}


@pytest.mark.parametrize("change, field", [
    ({"name": ""}, "name"), ({"version": ...}, "version"), ({"schema_version": True}, "schema_version"),
    ({"row_counts": {"clips": 1, "tracks": 5}}, "row_counts"),
    ({"row_counts": {"clips": 1, "tracks": 5, "map": 2}, "table_hashes": {"signals": "h"}}, "row_counts"),
    ({"chunk_clips": 0}, "chunk_clips"), ({"source": {"params": {}}}, "source"),
    ({"source": {"name": "t", "params": []}}, "source"), ({"created": 5}, "created"), ({"run_id": 3}, "run_id"),
    ({"parents": ["a", 1]}, "parents"), ({"scenarios": []}, "scenarios"),
])
def test_check_manifest_names_the_field(change, field):
    check_manifest(_manifest(), "m.json")
    with pytest.raises(Rad2InputError) as e:
        check_manifest(_manifest(**change), "m.json")
    assert (e.value.file, e.value.field) == ("m.json", field) and repr(field) in e.value.message


def test_check_manifest_accepts_the_optional_fields():
    check_manifest(_manifest(run_id=None, parents=None, chunk_clips=4, scenarios={"curve": 1},
                             row_counts={"clips": 1, "tracks": 5, "map": 2, "signals": 0},
                             table_hashes={"signals": "h"}), "m.json")
    with pytest.raises(Rad2InputError, match="not a JSON object"):
        check_manifest([], "m.json")
