"""Data integrity (``data/integrity``): a flipped Parquet page refused on read, datasets
written before checksums still open, the manifest checksum refusing a changed field, a
huge map coordinate refused on open, and every real sample ingested, read back and
verified. (``rad2 datasets verify``: ``test_verify.py``; the bounds: ``test_schema.py``; the
page checksums themselves: ``test_parquet_io.py``.)"""

from __future__ import annotations

import json

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from dataset_files import chunk_middle, flip_bit, one_line_exit_2, small_dataset
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.data import write
from rad2cli.data.parquet_io import write_table
from rad2cli.data.store import open_dataset, write_dataset
from rad2cli.data.verify import verify_datasets
from rad2cli.errors import Rad2InputError

runner = CliRunner()


# --- page checksums ---------------------------------------------------------------------------


def test_flipped_tracks_page_is_one_line_exit_2(rad2_home, clip_factory):
    ds = small_dataset(clip_factory)
    p = ds.path / "tracks.parquet"
    flip_bit(p, chunk_middle(p, "x"))
    with pytest.raises(Rad2InputError, match="page checksum mismatch"):
        list(open_dataset("d"))
    line = one_line_exit_2(runner.invoke(app, ["datasets", "show", "d", "--clips"]))
    assert "tracks.parquet" in line and "page_checksum" in line
    assert "unreadable" in runner.invoke(app, ["datasets", "verify", "d"]).stdout


def test_datasets_without_checksums_still_open(rad2_home, clip_factory, monkeypatch):
    """A version written before page checksums and manifest hashes opens, reads and verifies."""
    monkeypatch.setattr(write, "WRITE_OPTIONS", {})
    ds = small_dataset(clip_factory)
    m = json.loads((ds.path / "manifest.json").read_text())
    for k in ("file_sha256", "manifest_sha256"):
        m.pop(k)
    (ds.path / "manifest.json").write_text(json.dumps(m))
    assert [c.clip_id for c in open_dataset("d")] == ["c0", "c1", "c2"]
    checks = verify_datasets("d")
    assert {c.status for c in checks} == {"intact"}
    assert [c.detail for c in checks][:3] == ["decoded; no byte hash recorded"] * 3


def test_a_flipped_digest_key_is_not_taken_for_an_older_manifest(rad2_home, clip_factory):
    ds = small_dataset(clip_factory)
    p = ds.path / "manifest.json"
    p.write_text(p.read_text().replace('"manifest_sha256"', '"manifest_sha257"'))
    with pytest.raises(Rad2InputError, match="does not match its checksum"):
        open_dataset("d")


def test_manifest_checksum_refuses_a_changed_field(rad2_home, clip_factory):
    ds = small_dataset(clip_factory)
    p = ds.path / "manifest.json"
    m = json.loads(p.read_text())
    p.write_text(p.read_text().replace(m["created"], m["created"].replace("T", "t")))
    with pytest.raises(Rad2InputError, match="manifest does not match its checksum"):
        open_dataset("d")
    (c,) = [c for c in verify_datasets("d") if c.file == "manifest.json"]
    assert (c.status, c.detail) == ("modified", "does not match manifest_sha256")


# --- plausibility bounds ---------------------------------------------------------------------------


def test_huge_map_coordinate_in_map_parquet_is_one_line(rad2_home, clip_factory):
    """1e304 is finite and used to overflow in sim/scene.py:_pieces; now the read refuses it."""
    ds = small_dataset(clip_factory)
    t = pq.read_table(ds.path / "map.parquet")
    xs = t["xs"].to_pylist()
    xs[0][3] = 1e304
    write_table(t.set_column(t.column_names.index("xs"), "xs", pa.array(xs, t.schema.field("xs").type)),
                ds.path / "map.parquet")
    line = one_line_exit_2(runner.invoke(app, ["sim", "run", "--dataset", "d", "--planner", "log_replay",
                                                "--record", "0"]))
    assert "clip c0" in line and "field xs" in line and "farther than 1e+07 m" in line


def test_every_real_sample_ingests_reads_back_and_verifies(rad2_home, shared_data):
    """The bounds hold for real logs (AV2 and WOMD city frames, nuScenes via ScenarioNet)."""
    from rad2cli.data.sources import av2, av2_sensor, scenarionet, womd

    sources = {"av2": (av2.read, "av2/forecasting"), "av2-sensor": (av2_sensor.read, "av2/sensor_logs"),
               "womd": (womd.read, "womd"), "scenarionet": (scenarionet.read, "scenarionet")}
    for name, (read, sub) in sources.items():
        clips = list(read(shared_data / sub))
        assert clips, name
        ds = write_dataset(name.replace("-", "_"), clips, source=name)
        back = list(open_dataset(ds.ref))
        assert [c.clip_id for c in back] == [c.clip_id for c in clips]
        assert {c.status for c in verify_datasets(ds.ref)} == {"intact"}, name


