"""``rad2 datasets verify`` (``data/verify``): which versions a reference selects, and each
file of a version told intact, modified (bytes or content) or unreadable, the version hash
recomputed, subsets and extra tables covered."""

from __future__ import annotations

import json
import os

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from dataset_files import one_line_exit_2, small_dataset
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.data.integrity import seal_manifest
from rad2cli.data.parquet_io import write_table
from rad2cli.data.store import open_dataset, write_dataset
from rad2cli.data.verify import select_versions, verify_datasets, verify_version
from rad2cli.errors import Rad2InputError

runner = CliRunner()


def test_select_versions_by_reference(rad2_home, clip_factory):
    a1 = small_dataset(clip_factory, 1, name="a")
    a2 = small_dataset(clip_factory, 2, name="a")
    b = small_dataset(clip_factory, 1, name="b")
    assert select_versions() == [a1.path, a2.path, b.path]
    assert select_versions("a") == [a1.path, a2.path]
    assert select_versions(f"a@{a2.version[:5]}") == [a2.path]
    for ref, msg in (("a:safety", "drop the :SUBSET part"), ("zz", "unknown dataset 'zz'"),
                     ("a@ffffffffff", "no version")):
        with pytest.raises(Rad2InputError, match=msg):
            select_versions(ref)
    assert select_versions(root=rad2_home / "nothing") == []


def test_verify_version_lists_each_file_once(rad2_home, clip_factory):
    ds = small_dataset(clip_factory)
    checks = verify_version(ds.path)
    assert [c.file for c in checks] == ["clips.parquet", "tracks.parquet", "map.parquet", "manifest.json"]
    assert {c.dataset for c in checks} == {f"d@{ds.version}"} and all(c.seconds >= 0 for c in checks)


def test_verify_tells_intact_modified_and_unreadable(rad2_home, clip_factory):
    a = small_dataset(clip_factory, name="a")
    b = small_dataset(clip_factory, 4, name="b")
    res = runner.invoke(app, ["datasets", "verify"])
    assert res.exit_code == 0, res.output
    assert "8 files in 2 version(s) intact" in res.stdout
    # b: tracks with one value changed (a valid file with checksums): content differs
    t = pq.read_table(b.path / "tracks.parquet")
    x = t["x"].to_numpy().copy()
    x[5] += 0.25
    write_table(t.set_column(t.column_names.index("x"), "x", pa.array(x)), b.path / "tracks.parquet")
    # b: map re-encoded with another codec, row groups kept: bytes differ, values equal
    f = pq.ParquetFile(b.path / "map.parquet")
    groups = [f.read_row_group(i) for i in range(f.metadata.num_row_groups)]
    with pq.ParquetWriter(b.path / "map.parquet", f.schema_arrow, compression="snappy") as w:
        for g in groups:
            w.write_table(g)
    os.remove(b.path / "clips.parquet")
    got = {(c.dataset.split("@")[0], c.file): (c.status, c.detail) for c in verify_datasets()}
    assert got[("a", "tracks.parquet")] == ("intact", "bytes match file_sha256")
    assert got[("b", "tracks.parquet")] == ("modified", "content differs from table_hashes")
    assert got[("b", "map.parquet")][0] == "modified" and "decoded values match" in got[("b", "map.parquet")][1]
    assert got[("b", "clips.parquet")] == ("unreadable", "missing")
    line = one_line_exit_2(runner.invoke(app, ["datasets", "verify", "b"]))
    assert "3 of 4 files in 1 version(s) failed verification" in line
    deep = runner.invoke(app, ["datasets", "verify", f"a@{a.version[:6]}", "--deep"])
    assert deep.exit_code == 0 and deep.stdout.count("content hash recomputed") == 3, deep.output
    one_line_exit_2(runner.invoke(app, ["datasets", "verify", "nope"]))
    one_line_exit_2(runner.invoke(app, ["datasets", "verify", "a:safety"]))


def test_verify_catches_a_swapped_version_hash(rad2_home, clip_factory):
    """Table hashes rewritten consistently but not the version: the version check catches it."""
    ds = small_dataset(clip_factory)
    m = json.loads((ds.path / "manifest.json").read_text())
    m["table_hashes"]["map"] = "0" * 64
    (ds.path / "manifest.json").write_text(json.dumps(seal_manifest(m)))  # resealed: only the version check can tell
    got = {c.file: c for c in verify_datasets("d")}
    assert got["map.parquet"].status == "intact"  # bytes match, and the manifest's hash stands for them
    assert got["manifest.json"].status == "modified" and "version hash" in got["manifest.json"].detail


def test_verify_covers_subsets_and_extra_tables(rad2_home, clip_factory):
    stats = pa.table({"clip_id": ["c0", "c1"], "reward_std": [0.1, 0.2]})
    ds = write_dataset("cur", [clip_factory("c0"), clip_factory("c1")], source="test",
                       subsets={"safety/eval": ["c0"], "efficiency/train": ["c1"]}, extra_tables={"curation": stats})
    got = {c.file: c.status for c in verify_datasets("cur")}
    assert got == {"clips.parquet": "intact", "tracks.parquet": "intact", "map.parquet": "intact",
                   "curation.parquet": "intact", "subsets.json": "intact", "manifest.json": "intact"}
    assert open_dataset("cur:safety").clip_ids == ["c0"]
    (ds.path / "subsets.json").write_text(json.dumps({"safety/eval": ["c1"], "efficiency/train": ["c0"]}))
    write_table(pa.table({"clip_id": ["c0", "c1"], "reward_std": [0.1, 0.3]}), ds.path / "curation.parquet")
    got = {c.file: (c.status, c.detail) for c in verify_datasets("cur")}
    assert got["subsets.json"][0] == "modified" and got["curation.parquet"][0] == "modified"
    assert got["manifest.json"] == ("modified", "content does not match the version hash")


