import json
from dataclasses import replace

import numpy as np
import pyarrow.parquet as pq
import pytest

from rad2cli.data.store import list_datasets, open_dataset, write_dataset
from rad2cli.errors import Rad2InputError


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


def test_bad_names_and_refs(tmp_path, clip_factory):
    for name in ("../x", "a/b", "..", ""):
        with pytest.raises(Rad2InputError, match="invalid dataset name"):
            write_dataset(name, [clip_factory()], source="test", root=tmp_path)
    with pytest.raises(Rad2InputError, match="unknown dataset"):
        open_dataset("nope", tmp_path)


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


def test_staging_left_by_a_killed_writer_is_swept_by_the_next_write(tmp_path, clip_factory):
    """A SIGKILL skips the cleanup of a half-written version; the next write removes
    folders whose writer died, and keeps those of a live one."""
    import os
    import platform
    import subprocess
    import sys

    st = tmp_path / ".staging"
    st.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    for name, pid in (("ds-dead", int(dead.stdout)), ("ds-live", os.getpid())):
        (st / name).mkdir()
        (st / name / "clips.parquet").write_bytes(b"half")
        (st / f"{name}.owner").write_text(json.dumps({"pid": pid, "host": platform.node()}))
    (st / "ds-old").mkdir()  # written before owner files existed, two days ago
    os.utime(st / "ds-old", (0, 0))
    write_dataset("ds", [clip_factory("a")], source="test", root=tmp_path)
    assert sorted(p.name for p in st.iterdir()) == ["ds-live", "ds-live.owner"]
