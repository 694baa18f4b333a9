"""Writing onto a full filesystem: one line naming the file ("no space left on device"),
CLI exit 2, and nothing half-written (no dataset version, no run, no partial checkpoint,
staging cleaned). ENOSPC is injected by patching the write functions, and, where this
process may mount one, by a real 256 KiB tmpfs."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.data.store import write_dataset
from rad2cli.errors import Rad2InputError

runner = CliRunner()


def _enospc(*_a, **_k):
    raise OSError(errno.ENOSPC, "No space left on device")


def _left(root: Path) -> list[str]:
    """Everything under ``root`` except empty staging folders."""
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if not (p.is_dir() and p.name == ".staging"))


def _fail_after(n: int, real):
    calls = {"n": 0}

    def f(*a, **k):
        calls["n"] += 1
        if calls["n"] > n:
            _enospc()
        return real(*a, **k)
    return f


@pytest.mark.parametrize("after", [0, 2, 5])
def test_dataset_write_enospc_leaves_nothing(tmp_path, monkeypatch, clip_factory, after):
    monkeypatch.setattr(pq.ParquetWriter, "write_table", _fail_after(after, pq.ParquetWriter.write_table))
    root = tmp_path / "datasets"
    clips = [clip_factory(f"c{i}") for i in range(20)]
    with pytest.raises(Rad2InputError) as e:
        write_dataset("d", clips, source="test", root=root, chunk_clips=2)
    msg = str(e.value)
    assert msg.startswith("no space left on device while writing dataset d") and "\n" not in msg
    assert "(file " in msg and ".parquet" in msg
    assert _left(root) == []  # no version folder, staging emptied


def test_dataset_manifest_enospc_leaves_nothing(tmp_path, monkeypatch, clip_factory):
    real = Path.write_text

    def write_text(self, *a, **k):
        if self.name == "manifest.json":
            _enospc()
        return real(self, *a, **k)

    monkeypatch.setattr(Path, "write_text", write_text)
    root = tmp_path / "datasets"
    with pytest.raises(Rad2InputError, match="no space left on device.*manifest.json"):
        write_dataset("d", [clip_factory()], source="test", root=root)
    assert _left(root) == []


def test_other_write_errors_are_not_called_disk_full(tmp_path, monkeypatch, clip_factory):
    def eacces(*_a, **_k):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(pq.ParquetWriter, "write_table", eacces)
    root = tmp_path / "datasets"
    with pytest.raises(PermissionError):
        write_dataset("d", [clip_factory()], source="test", root=root)
    assert _left(root) == []


def test_cli_ingest_on_full_disk_one_line_exit_2(rad2_home, monkeypatch):
    monkeypatch.setattr(pq.ParquetWriter, "write_table", _fail_after(1, pq.ParquetWriter.write_table))
    res = runner.invoke(app, ["ingest", "synthetic", "--clips", "12", "--seed", "0", "--name", "full",
                              "--workers", "1"])
    assert res.exit_code == 2, (res.stdout, res.stderr, res.exception)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: no space left on device"), res.stderr
    assert "(file " in lines[0]
    assert _left(rad2_home / "datasets") == []
    runs = rad2_home / "runs"
    assert not runs.exists() or _left(runs) == []  # the ingest run is not kept either


# --- checkpoints -------------------------------------------------------------------------------

def _tiny():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fuzz"))
    from formats import _tiny_generator

    return _tiny_generator()


def _partial_then_enospc(tensors, filename, metadata=None):
    Path(filename).write_bytes(b"\x00" * 1000)  # some bytes reached the disk before it filled
    _enospc()


def test_checkpoint_enospc_leaves_no_partial_file(tmp_path, monkeypatch):
    from rad2cli.models import checkpoint as ck

    gen = _tiny()
    good = ck.save_checkpoint(gen, tmp_path / "last.safetensors", {"epoch": 0})
    before = good.read_bytes()
    monkeypatch.setattr(ck, "save_file", _partial_then_enospc)
    with pytest.raises(Rad2InputError) as e:
        ck.save_checkpoint(gen, good, {"epoch": 1})
    assert str(e.value).startswith("no space left on device") and f"(file {good})" in str(e.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.safetensors"]  # no temp file left
    assert good.read_bytes() == before  # the previous checkpoint is intact
    ck.load_generator(good)
    with pytest.raises(Rad2InputError, match="no space left on device"):
        ck.save_checkpoint(gen, tmp_path / "new.safetensors")
    assert not (tmp_path / "new.safetensors").exists()


# --- a real full filesystem (tmpfs), where this process may mount one --------------------------

@pytest.fixture
def tiny_fs(tmp_path):
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        with open(mnt / "filler", "wb") as f:  # leave about 24 KiB free
            f.write(b"\x00" * (232 * 1024))
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_real_full_tmpfs(tiny_fs, clip_factory):
    root = tiny_fs / "datasets"
    with pytest.raises(Rad2InputError, match="no space left on device while writing dataset big"):
        write_dataset("big", [clip_factory(f"c{i}", steps=201) for i in range(60)], source="test", root=root)
    assert _left(root) == []
    from rad2cli.models.checkpoint import save_checkpoint

    with pytest.raises(Rad2InputError, match="no space left on device"):
        save_checkpoint(_tiny(), tiny_fs / "ck" / "gen.safetensors")
    assert list((tiny_fs / "ck").iterdir()) == []
    import torch

    from rad2cli.models.checkpoint import save_training_state

    with pytest.raises(Rad2InputError, match="no space left on device"):
        save_training_state(tiny_fs / "ck" / "training_state.pt", {"w": torch.zeros(100_000)})
    assert list((tiny_fs / "ck").iterdir()) == []


def test_training_state_enospc_leaves_nothing(tmp_path, monkeypatch):
    import torch

    from rad2cli.models import checkpoint as ck

    state = {"epoch": 0, "step": 3, "w": torch.zeros(1000)}
    p = ck.save_training_state(tmp_path / "training_state.pt", state)
    before = p.read_bytes()
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, f):
            self.f = f

        def write(self, data):
            self.f.write(bytes(data)[:100])  # part of it lands, then the disk is full
            _enospc()

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

    monkeypatch.setattr(ck.os, "fdopen", lambda fd, mode: Full(real_fdopen(fd, mode)))
    with pytest.raises(Rad2InputError) as e:
        ck.save_training_state(p, {**state, "epoch": 1})
    assert str(e.value).startswith("no space left on device") and f"(file {p})" in str(e.value)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["training_state.pt"]
    assert p.read_bytes() == before
