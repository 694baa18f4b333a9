"""A dataset version opened for reading (``data/dataset``): its manifest refused when
missing, corrupt or of another schema; stored subsets by full name, first or second part;
the objectives and per-clip statistics of a curated version; a table with the wrong row
count or missing; clips by id; the content hashes recomputed."""

from __future__ import annotations

import json

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rad2cli.data.dataset import Dataset
from rad2cli.data.integrity import seal_manifest
from rad2cli.data.parquet_io import write_table
from rad2cli.data.store import open_dataset, write_dataset
from rad2cli.errors import Rad2InputError

SUBSETS = {"safety/train": ["c0", "c1"], "safety/eval": ["c2"], "efficiency/eval": ["c3", "c2"]}


@pytest.fixture
def curated(tmp_path, clip_factory):
    stats = pa.table({"clip_id": ["c0", "c2"], "reward_std": [0.5, 0.25]})
    return write_dataset("cur", [clip_factory(f"c{i}") for i in range(5)], source="t", root=tmp_path, chunk_clips=2,
                         subsets=SUBSETS, extra_tables={"curation": stats})


def test_subsets_by_name_first_part_and_second_part(curated):
    assert curated.subsets == SUBSETS and curated.subset_ids("safety/eval") == ["c2"]
    assert curated.subset_ids("safety") == ["c2", "c0", "c1"]  # safety/eval, then safety/train (sorted names)
    assert curated.subset_ids("eval") == ["c3", "c2"]  # efficiency/eval, then safety/eval; c2 once
    with pytest.raises(Rad2InputError, match="has no subset 'train2'.*subsets: efficiency/eval, safety/eval"):
        curated.subset_ids("train2")
    sub = Dataset(curated.path, subset="eval")
    assert sub.clip_ids == ["c2", "c3"] and len(sub) == 2  # in dataset order
    assert [c.clip_id for c in sub] == ["c2", "c3"] and sub.ref == f"cur@{curated.version}:eval"
    assert sub.version_ref == f"cur@{curated.version}"


def test_objectives_and_statistics_of_a_curated_version(curated):
    assert curated.objectives() == {"c3": "efficiency", "c2": "efficiency", "c0": "safety", "c1": "safety"}
    assert curated.clip_statistics("c2") == {"clip_id": "c2", "reward_std": 0.25}
    assert curated.clip_statistics("c4") == {}
    curated.verify()


def test_clips_by_id_in_the_order_given(curated):
    assert [c.clip_id for c in curated.clips(["c4", "c0", "c3"])] == ["c4", "c0", "c3"]
    assert curated.clip("c3").clip_id == "c3" and len(curated.clips()) == 5
    with pytest.raises(Rad2InputError, match="has no clip 'zz'") as e:
        curated.clips(["c0", "zz"])
    assert (e.value.clip, e.value.field) == ("zz", "clip_id")


def _edit_manifest(ds, edit):
    p = ds.path / "manifest.json"
    m = json.loads(p.read_text())
    edit(m)
    p.write_text(json.dumps(seal_manifest(m)))


def test_manifest_refusals(curated):
    _edit_manifest(curated, lambda m: m.update(schema_version=2))
    with pytest.raises(Rad2InputError, match="schema version 2 is not supported") as e:
        Dataset(curated.path)
    assert e.value.field == "schema_version"
    _edit_manifest(curated, lambda m: m.update(schema_version=1, row_counts={"clips": -1}))
    with pytest.raises(Rad2InputError) as e:
        Dataset(curated.path)
    assert e.value.field == "row_counts"
    (curated.path / "manifest.json").unlink()
    with pytest.raises(Rad2InputError, match="dataset has no manifest"):
        Dataset(curated.path)


def test_a_table_with_the_wrong_row_count_or_missing(tmp_path, clip_factory):
    ds = write_dataset("d", [clip_factory("a"), clip_factory("b")], source="t", root=tmp_path)
    t = pq.read_table(ds.path / "clips.parquet")
    write_table(t, ds.path / "clips.parquet.bak")
    write_table(t.slice(0, 1), ds.path / "clips.parquet")
    with pytest.raises(Rad2InputError, match="clips table has 1 rows, the manifest says 2") as e:
        Dataset(ds.path).clip_ids  # noqa: B018
    assert e.value.field == "row_counts"
    (ds.path / "clips.parquet.bak").rename(ds.path / "clips.parquet")
    (ds.path / "map.parquet").unlink()
    with pytest.raises(Rad2InputError, match="missing map table"):
        Dataset(ds.path).clip("a")


def test_subsets_file_naming_an_unknown_clip_or_malformed(curated):
    (curated.path / "subsets.json").write_text(json.dumps({"safety/eval": ["nope"]}))
    with pytest.raises(Rad2InputError, match="subset names a clip that is not in the dataset") as e:
        Dataset(curated.path, subset="safety").clip_ids  # noqa: B018
    assert e.value.clip == "nope"
    (curated.path / "subsets.json").write_text(json.dumps({"safety/eval": "c0"}))
    with pytest.raises(Rad2InputError, match="not an object of clip-id lists"):
        curated.subsets  # noqa: B018


def test_corrupt_tables_refused(tmp_path, clip_factory):
    ds = write_dataset("d", [clip_factory()], source="test", root=tmp_path)
    p = ds.path / "tracks.parquet"
    data = p.read_bytes()
    p.chmod(0o644)
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(Rad2InputError, match="corrupt Parquet.*tracks.parquet"):
        open_dataset("d", tmp_path).clip("c0")

    ds2 = write_dataset("e", [clip_factory()], source="test", root=tmp_path)
    t = pq.read_table(ds2.path / "tracks.parquet").drop(["vx"])
    pq.write_table(t, ds2.path / "tracks.parquet")
    with pytest.raises(Rad2InputError, match="missing column 'vx'.*field vx"):
        open_dataset("e", tmp_path).clip("c0")
    (ds2.path / "manifest.json").write_text("{not json")
    with pytest.raises(Rad2InputError, match="corrupt manifest"):
        open_dataset("e", tmp_path)
