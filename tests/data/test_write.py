"""Writing a dataset version (``data/write``): chunks as row groups, the manifest's fields,
subsets and extra tables checked and hashed into the version, progress events, an
identical version kept as it is, and a bad clip refused with nothing left behind."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rad2cli.data.write import write_dataset
from rad2cli.errors import Rad2InputError


def test_chunks_are_row_groups_and_the_manifest_records_them(tmp_path, clip_factory):
    clips = [clip_factory(f"c{i}", scenario="curve" if i % 2 else "merge") for i in range(5)]
    events = []
    ds = write_dataset("d", clips, source="synthetic", params={"seed": 3}, parents=["p@abc"], run_id="r1",
                       root=tmp_path, chunk_clips=2, on_event=lambda kind, info: events.append((kind, info)),
                       extra={"note": "x"})
    for t in ("clips", "tracks", "map"):
        assert pq.ParquetFile(ds.path / f"{t}.parquet").metadata.num_row_groups == 3, t
    m = json.loads((ds.path / "manifest.json").read_text())
    assert m["row_counts"] == {"clips": 5, "tracks": 5 * (3 * 81 - 5), "map": 35}
    assert (m["name"], m["chunk_clips"], m["run_id"], m["parents"], m["note"]) == ("d", 2, "r1", ["p@abc"], "x")
    assert m["source"] == {"name": "synthetic", "params": {"seed": 3}} and m["scenarios"] == {"curve": 2, "merge": 3}
    assert len(m["version"]) == 12 and ds.path.name == m["version"] and set(m["table_hashes"]) == {"clips", "tracks",
                                                                                                      "map"}
    assert events == [("advance", {"n": 1})] * 5
    assert not list((tmp_path / ".staging").iterdir())


def test_subsets_and_extra_tables_are_part_of_the_version(tmp_path, clip_factory):
    clips = [clip_factory("a"), clip_factory("b")]
    plain = write_dataset("d", clips, source="t", root=tmp_path)
    stats = pa.table({"clip_id": ["a", "b"], "v": [1.0, 2.0]})
    sub = write_dataset("d", clips, source="t", root=tmp_path, subsets={"safety/eval": ["a"]})
    ext = write_dataset("d", clips, source="t", root=tmp_path, extra_tables={"curation": stats})
    assert len({plain.version, sub.version, ext.version}) == 3
    assert json.loads((sub.path / "subsets.json").read_text()) == {"safety/eval": ["a"]}
    assert sub.manifest["subsets"] == {"safety/eval": 1} and ext.manifest["extra_tables"] == ["curation"]
    assert pq.read_table(ext.path / "curation.parquet").equals(stats)
    again = write_dataset("d", clips, source="t", root=tmp_path, subsets={"safety/eval": ["a"]})
    assert again.path == sub.path  # same content: the version already there is kept


@pytest.mark.parametrize("kw, match, field", [
    ({"subsets": {"Safety": ["a"]}}, "invalid subset name", "subset"),
    ({"subsets": {"safety/eval": ["a", "zz"]}}, "names clips that are not in the dataset", "subsets"),
    ({"extra_tables": {"tracks": pa.table({"x": [1]})}}, "would replace a clip table", "extra_tables"),
    ({"extra_tables": {"signals": pa.table({"x": [1]})}}, "would replace a clip table", "extra_tables"),
])
def test_bad_subsets_and_extra_tables_leave_nothing(tmp_path, clip_factory, kw, match, field):
    with pytest.raises(Rad2InputError, match=match) as e:
        write_dataset("d", [clip_factory("a")], source="t", root=tmp_path, **kw)
    assert e.value.field == field
    assert not (tmp_path / "d").exists() and list((tmp_path / ".staging").iterdir()) == []


def test_no_clips_is_refused(tmp_path):
    with pytest.raises(Rad2InputError, match="no clips to write"):
        write_dataset("d", [], source="t", root=tmp_path)
    assert not (tmp_path / "d").exists()


def test_bad_clip_leaves_nothing(tmp_path, clip_factory):
    good = clip_factory("a")
    bad = clip_factory("b")
    x = bad.x.copy()
    x[1, 10] = np.nan
    bad = replace(bad, x=x)
    with pytest.raises(Rad2InputError, match=r"NaN.*clip b.*field x"):
        write_dataset("d", [good, bad], source="test", root=tmp_path)
    assert not (tmp_path / "d").exists()
    assert list((tmp_path / ".staging").iterdir()) == []


@pytest.mark.parametrize("change,field", [
    (lambda c: replace(c, ego_track_id="nobody"), "ego_track_id"),
    (lambda c: replace(c, **{k: getattr(c, k)[:, :40] for k in ("x", "y", "yaw", "vx", "vy", "length", "width", "valid")}), "num_steps"),
    (lambda c: replace(c, kinds=np.array(["vehicle", "truck", "pedestrian"], dtype=object)), "kind"),
])
def test_validation_names_field(tmp_path, clip_factory, change, field):
    with pytest.raises(Rad2InputError, match=f"field {field}"):
        write_dataset("d", [change(clip_factory("z"))], source="test", root=tmp_path)
