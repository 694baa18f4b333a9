"""``rad2 datasets merge``: lineage, unique clip ids, subsets and per-clip tables carried
over, the rows copied exactly; and errors that name the right table's file."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.data.merge import merged_ids
from rad2cli.recipes.ingest import merge_datasets
from rad2cli.data.store import open_dataset, write_dataset
from rad2cli.errors import Rad2InputError

runner = CliRunner()


@pytest.fixture
def parents(rad2_home, clip_factory):
    """a: c0, c1 (subset safety/eval = [c1], per-clip table curation); b: c1, c2 (c1 collides)."""
    a = write_dataset("a", [clip_factory("c0"), clip_factory("c1", speed=8.0)], source="test",
                      subsets={"safety/eval": ["c1"]},
                      extra_tables={"curation": pa.table({"clip_id": ["c0", "c1"], "reward_std": [0.1, 0.2]})})
    b = write_dataset("b", [clip_factory("c1", speed=12.0), clip_factory("c2")], source="test",
                      subsets={"safety/eval": ["c2"], "efficiency/eval": ["c1"]})
    return a, b


def _same_clip(x, y) -> None:
    for k in ("x", "y", "yaw", "vx", "vy", "length", "width", "valid"):
        np.testing.assert_array_equal(getattr(x, k), getattr(y, k))
    assert [(m.element_id, m.kind) for m in x.map] == [(m.element_id, m.kind) for m in y.map]
    assert (x.source, x.scenario, x.dt, x.ego_track_id) == (y.source, y.scenario, y.dt, y.ego_track_id)


def test_merge_namespaces_colliding_ids_and_keeps_lineage(parents):
    a, b = parents
    ds, run_id = merge_datasets(["a", "b"], "ab")
    assert ds.clip_ids == ["c0", "a/c1", "b/c1", "c2"]  # only the colliding id is namespaced, in both parents
    assert ds.manifest["parents"] == [a.version_ref, b.version_ref]
    assert ds.manifest["source"] == {"name": "merge", "params": {"parents": [a.ref, b.ref]}}
    assert ds.manifest["run_id"] == run_id and ds.manifest["merge"]["renamed_clips"] == 2
    _same_clip(ds.clip("a/c1"), a.clip("c1"))  # rows copied exactly
    _same_clip(ds.clip("b/c1"), b.clip("c1"))
    _same_clip(ds.clip("c0"), a.clip("c0"))
    assert ds.subsets == {"efficiency/eval": ["b/c1"], "safety/eval": ["a/c1", "c2"]}
    origin = pq.read_table(ds.path / "merge.parquet").to_pylist()
    assert origin[1] == {"clip_id": "a/c1", "parent": a.version_ref, "parent_clip_id": "c1"}
    cur = pq.read_table(ds.path / "curation.parquet").to_pydict()
    assert cur == {"clip_id": ["c0", "a/c1"], "reward_std": [0.1, 0.2]}
    ds.verify()  # the version is the hash of the copied content
    from rad2cli.tracking.runs import find_run

    info = find_run(run_id)
    assert info["command"] == "datasets merge" and info["parents"]["datasets"] == [a.version_ref, b.version_ref]
    assert info["outputs"]["datasets"] == [ds.ref]


def test_merge_of_a_subset_and_of_two_versions_of_one_name(parents, clip_factory):
    a, b = parents
    ds, _ = merge_datasets(["a:safety", "b"], "sub")
    assert ds.clip_ids == ["a/c1", "b/c1", "c2"] and ds.subsets["safety/eval"] == ["a/c1", "c2"]
    a2 = write_dataset("a", [clip_factory("c0", speed=5.0)], source="test")
    ids = merged_ids([open_dataset(a.version_ref), a2])
    assert ids == [{"c0": f"{a.version_ref}/c0", "c1": "c1"}, {"c0": f"{a2.version_ref}/c0"}]


def test_merge_cli_and_bad_input_leave_nothing(parents, rad2_home):
    res = runner.invoke(app, ["datasets", "merge", "a", "b", "--name", "ab"])
    assert res.exit_code == 0, res.output
    assert "4 clips from 2 parents (2 clip ids namespaced)" in res.stdout
    before = sorted(p.name for p in (rad2_home / "datasets").iterdir())
    runs = sorted(p.name for p in (rad2_home / "runs").iterdir())
    for args, needle in ((["a", "a"], "named twice"), (["a"], "at least two"), (["a", "nope"], "unknown dataset"),
                         (["a", "b", "--name", "x/y"], "invalid dataset name")):
        res = runner.invoke(app, ["datasets", "merge", *args, *([] if "--name" in args else ["--name", "m"])])
        assert res.exit_code == 2, res.output
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and needle in lines[0], res.stderr
    assert sorted(p.name for p in (rad2_home / "datasets").iterdir()) == before
    assert sorted(p.name for p in (rad2_home / "runs").iterdir()) == runs


def test_a_namespaced_id_that_exists_already_is_refused(rad2_home, clip_factory):
    write_dataset("a", [clip_factory("c1")], source="test")
    write_dataset("b", [clip_factory("c1"), clip_factory("a/c1")], source="test")
    with pytest.raises(Rad2InputError, match="another parent already has.*clip a/c1"):
        merge_datasets(["a", "b"], "ab")


def _rewrite(path, table):
    path.chmod(0o644)
    pq.write_table(table, path)


def test_a_bad_map_element_is_reported_in_map_parquet(tmp_path, clip_factory):
    ds = write_dataset("d", [clip_factory("c0")], source="test", root=tmp_path)
    t = pq.read_table(ds.path / "map.parquet").to_pydict()
    t["xs"][0] = [float("nan")] * len(t["xs"][0])
    _rewrite(ds.path / "map.parquet", pa.table(t, schema=pq.read_schema(ds.path / "map.parquet")))
    with pytest.raises(Rad2InputError) as err:
        open_dataset("d", tmp_path).clip("c0")
    assert err.value.file == str(ds.path / "map.parquet") and err.value.field == "xs" and err.value.clip == "c0"
    t["xs"][0], t["kind"][0] = [0.0] * len(t["ys"][0]), "teleporter"
    _rewrite(ds.path / "map.parquet", pa.table(t, schema=pq.read_schema(ds.path / "map.parquet")))
    with pytest.raises(Rad2InputError, match=r"unknown map kind .*map\.parquet.*field kind"):
        open_dataset("d", tmp_path).clip("c0")


def test_track_and_clip_fields_name_their_own_files(tmp_path, clip_factory):
    ds = write_dataset("d", [clip_factory("c0")], source="test", root=tmp_path)
    tr = pq.read_table(ds.path / "tracks.parquet").to_pydict()
    tr["vx"] = [500.0] * len(tr["vx"])
    _rewrite(ds.path / "tracks.parquet", pa.table(tr, schema=pq.read_schema(ds.path / "tracks.parquet")))
    with pytest.raises(Rad2InputError, match=r"speed above .*tracks\.parquet.*field vx"):
        open_dataset("d", tmp_path).clip("c0")
    ds2 = write_dataset("e", [clip_factory("c0")], source="test", root=tmp_path)
    cl = pq.read_table(ds2.path / "clips.parquet").to_pydict()
    cl["dt"] = [5.0]
    _rewrite(ds2.path / "clips.parquet", pa.table(cl, schema=pq.read_schema(ds2.path / "clips.parquet")))
    with pytest.raises(Rad2InputError, match=r"dt 5.0 s out of range .*clips\.parquet.*field dt"):
        open_dataset("e", tmp_path).clip("c0")


def test_a_flipped_page_of_a_parents_extra_table_is_refused_naming_its_file(rad2_home, clip_factory):
    """Extra tables (curation, say) are read with page checksums verified, as the clips,
    tracks and map are: a flipped bit that would read back as a changed value is one line
    naming the file (it was merged silently before)."""
    from rad2cli.data.parquet_io import write_table

    n = 4096
    table = pa.table({"clip_id": ["c0"] * n, "value": np.arange(n, dtype=np.float64)})
    a = write_dataset("a", [clip_factory("c0")], source="test", extra_tables={"curation": table})
    write_dataset("b", [clip_factory("c2")], source="test")
    p = a.path / "curation.parquet"
    p.chmod(0o644)
    write_table(table, p, compression="none", use_dictionary=False)  # plain doubles: a flip decodes silently
    col = pq.ParquetFile(p).metadata.row_group(0).column(1)
    b = bytearray(p.read_bytes())
    b[col.data_page_offset + col.total_compressed_size // 2 + 8] ^= 1 << 3
    p.write_bytes(bytes(b))
    assert not pq.read_table(p).equals(table)  # what the merge read before: a changed value, no error
    with pytest.raises(Rad2InputError, match=r"page checksum mismatch") as err:
        merge_datasets(["a", "b"], "ab")
    assert err.value.file == str(p)
    p.unlink()
    with pytest.raises(Rad2InputError, match="missing extra table 'curation'"):
        merge_datasets(["a", "b"], "ab")
