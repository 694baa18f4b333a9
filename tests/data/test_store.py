"""The data layer's front door (``data/store``): clips written as a version named by its
content hash, read back whole, by id and in a given order; same content, same version;
changed content, a new one; versions opened by prefix. (Each concept behind it has its own
file: ``test_write.py``, ``test_dataset.py``, ``test_refs.py``, ``test_staging.py``,
``test_layout.py``.)"""

import json

import numpy as np
import pyarrow.parquet as pq

from rad2cli.data import store
from rad2cli.data.store import list_datasets, open_dataset, write_dataset


def _same(a, b):
    assert a.clip_id == b.clip_id and a.scenario == b.scenario and a.dt == b.dt
    assert list(a.track_ids) == list(b.track_ids)
    np.testing.assert_array_equal(a.valid, b.valid)
    for k in ("x", "y", "vx", "length"):
        np.testing.assert_allclose(getattr(a, k)[a.valid], getattr(b, k)[b.valid], atol=1e-5)
    assert [m.element_id for m in a.map] == [m.element_id for m in b.map]
    np.testing.assert_allclose(a.map[0].xs, b.map[0].xs)


def test_round_trip_and_version_is_content_hash(tmp_path, clip_factory):
    clips = [clip_factory(f"c{i}", lead_gap=20 + i) for i in range(11)]
    ds = write_dataset("demo", clips, source="test", root=tmp_path, chunk_clips=4)
    assert len(ds) == 11
    got = list(ds)
    for a, b in zip(clips, got):
        _same(a, b)
    _same(clips[6], ds.clip("c6"))
    assert [c.clip_id for c in ds.clips(["c9", "c1"])] == ["c9", "c1"]
    # invalid steps before a track starts are not stored and come back invalid
    assert not ds.clip("c0").valid[2, :5].any()
    # same content -> same version, nothing overwritten
    ds2 = write_dataset("demo", clips, source="test", root=tmp_path, chunk_clips=4)
    assert ds2.version == ds.version and len(list_datasets(tmp_path)) == 1
    # changed content -> new version
    clips[3] = clip_factory("c3", lead_gap=99)
    ds3 = write_dataset("demo", clips, source="test", root=tmp_path, chunk_clips=4)
    assert ds3.version != ds.version
    assert open_dataset("demo", tmp_path).version == ds3.version
    assert open_dataset(f"demo@{ds.version[:6]}", tmp_path).version == ds.version
    m = json.loads((ds.path / "manifest.json").read_text())
    assert m["row_counts"]["clips"] == 11 and m["source"]["name"] == "test"
    assert pq.ParquetFile(ds.path / "tracks.parquet").num_row_groups == 3


def test_the_front_door_re_exports_each_concept():
    from rad2cli.data import dataset, layout, refs, staging, write

    assert store.write_dataset is write.write_dataset and store.Dataset is dataset.Dataset
    assert store.open_dataset is refs.open_dataset and store.sweep_staging is staging.sweep_staging
    assert store.TABLES == layout.TABLES == ("clips", "tracks", "map") and set(store.__all__) <= set(dir(store))
