"""The staging folder a version is written in (``data/staging``): its owner file, a failed
write abandoned (writers closed, folder and owner file gone), and the sweep of folders whose
writer died or, without an owner file, that are older than a day."""

from __future__ import annotations

import json
import os
import platform

import pyarrow as pa
import pyarrow.parquet as pq

from rad2cli.data.staging import abandon, open_staging, owner_file, sweep_staging


def test_open_staging_writes_the_owner_file(tmp_path):
    root = tmp_path / ".staging"
    tmp = open_staging(root, "demo")
    assert tmp.parent == root and tmp.name.startswith("demo-") and tmp.is_dir()
    assert owner_file(tmp) == root / f"{tmp.name}.owner"
    assert json.loads(owner_file(tmp).read_text()) == {"pid": os.getpid(), "host": platform.node()}
    assert sweep_staging(root) == [] and tmp.is_dir()  # a live writer's folder stays


def test_abandon_closes_writers_and_removes_everything(tmp_path):
    tmp = open_staging(tmp_path, "demo")
    w = pq.ParquetWriter(tmp / "t.parquet", pa.schema([("x", pa.int64())]))
    abandon({"t": w}, tmp)
    assert not w.is_open and list(tmp_path.iterdir()) == []


def test_sweep_keeps_other_hosts_and_young_folders(tmp_path):
    (tmp_path / "other-host").mkdir()
    owner_file(tmp_path / "other-host").write_text(json.dumps({"pid": 1, "host": "not-" + platform.node()}))
    (tmp_path / "young").mkdir()  # no owner file, just made
    (tmp_path / "bad-owner").mkdir()
    owner_file(tmp_path / "bad-owner").write_text("{broken")  # unreadable owner: judged by age
    os.utime(tmp_path / "bad-owner", (0, 0))
    (tmp_path / "a-file").write_text("")
    gone = sweep_staging(tmp_path)
    assert gone == [tmp_path / "bad-owner"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "other-host", "other-host.owner", "young"]
    assert sweep_staging(tmp_path, max_age_s=-1.0) == [tmp_path / "young"]
    assert sweep_staging(tmp_path / "none") == []


def test_staging_left_by_a_killed_writer_is_swept_by_the_next_write(tmp_path, clip_factory):
    """A SIGKILL skips the cleanup of a half-written version; the next write removes
    folders whose writer died, and keeps those of a live one."""
    import subprocess
    import sys

    from rad2cli.data.write import write_dataset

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
