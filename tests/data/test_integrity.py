"""Data integrity: Parquet page checksums, file and manifest checksums, ``rad2 datasets
verify``, and plausibility bounds on ingest and on open (also on every real sample)."""

from __future__ import annotations

import json
import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.data import write
from rad2cli.data.clip import MapElement
from rad2cli.data.integrity import seal_manifest
from rad2cli.data.parquet_io import read_table, write_table
from rad2cli.data.schema import MAX_ABS_COORD_M, validate_clip
from rad2cli.data.store import open_dataset, write_dataset
from rad2cli.data.verify import verify_datasets
from rad2cli.errors import Rad2InputError

runner = CliRunner()


def _dataset(clip_factory, n: int = 3, name: str = "d"):
    return write_dataset(name, [clip_factory(f"c{i}") for i in range(n)], source="test", chunk_clips=2)


def _one_line_exit_2(res):
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error:"), (res.exit_code, res.output)
    return lines[0]


def _flip(path, offset: int, bit: int = 3) -> None:
    b = bytearray(path.read_bytes())
    b[offset] ^= 1 << bit
    path.write_bytes(bytes(b))


def _chunk_middle(path, column: str, row_group: int = 0) -> int:
    """A byte offset in the middle of a column chunk's pages (past the page header)."""
    cc = pq.ParquetFile(path).metadata.row_group(row_group)
    col = next(cc.column(i) for i in range(cc.num_columns) if cc.column(i).path_in_schema == column)
    start = col.dictionary_page_offset or col.data_page_offset
    return start + col.total_compressed_size // 2 + 8


# --- page checksums ---------------------------------------------------------------------------

def test_pyarrow_refuses_a_bit_flipped_inside_a_data_page(tmp_path):
    """Uncompressed PLAIN doubles: without verification the flip reads back as a changed
    value (silently); with it, pyarrow refuses the page. Older files without CRCs open."""
    t = pa.table({"x": np.arange(4096, dtype=np.float64)})
    p, old = tmp_path / "a.parquet", tmp_path / "old.parquet"
    write_table(t, p, compression="none", use_dictionary=False)
    pq.write_table(t, old, compression="none", use_dictionary=False)
    assert read_table(old).equals(t)  # no checksums: still opens with verification on
    _flip(p, _chunk_middle(p, "x"))
    silent = pq.read_table(p)  # what readers saw before
    assert not silent.equals(t) and (silent["x"].to_numpy() != t["x"].to_numpy()).sum() == 1
    with pytest.raises(OSError, match="CRC"):
        pq.read_table(p, page_checksum_verification=True)
    with pytest.raises(Rad2InputError, match=r"page checksum mismatch .*a\.parquet"):
        read_table(p)


def test_flipped_tracks_page_is_one_line_exit_2(rad2_home, clip_factory):
    ds = _dataset(clip_factory)
    p = ds.path / "tracks.parquet"
    _flip(p, _chunk_middle(p, "x"))
    with pytest.raises(Rad2InputError, match="page checksum mismatch"):
        list(open_dataset("d"))
    line = _one_line_exit_2(runner.invoke(app, ["datasets", "show", "d", "--clips"]))
    assert "tracks.parquet" in line and "page_checksum" in line
    assert "unreadable" in runner.invoke(app, ["datasets", "verify", "d"]).stdout


def test_datasets_without_checksums_still_open(rad2_home, clip_factory, monkeypatch):
    """A version written before page checksums and manifest hashes opens, reads and verifies."""
    monkeypatch.setattr(write, "WRITE_OPTIONS", {})
    ds = _dataset(clip_factory)
    m = json.loads((ds.path / "manifest.json").read_text())
    for k in ("file_sha256", "manifest_sha256"):
        m.pop(k)
    (ds.path / "manifest.json").write_text(json.dumps(m))
    assert [c.clip_id for c in open_dataset("d")] == ["c0", "c1", "c2"]
    checks = verify_datasets("d")
    assert {c.status for c in checks} == {"intact"}
    assert [c.detail for c in checks][:3] == ["decoded; no byte hash recorded"] * 3


def test_a_flipped_digest_key_is_not_taken_for_an_older_manifest(rad2_home, clip_factory):
    ds = _dataset(clip_factory)
    p = ds.path / "manifest.json"
    p.write_text(p.read_text().replace('"manifest_sha256"', '"manifest_sha257"'))
    with pytest.raises(Rad2InputError, match="does not match its checksum"):
        open_dataset("d")


def test_manifest_checksum_refuses_a_changed_field(rad2_home, clip_factory):
    ds = _dataset(clip_factory)
    p = ds.path / "manifest.json"
    m = json.loads(p.read_text())
    p.write_text(p.read_text().replace(m["created"], m["created"].replace("T", "t")))
    with pytest.raises(Rad2InputError, match="manifest does not match its checksum"):
        open_dataset("d")
    (c,) = [c for c in verify_datasets("d") if c.file == "manifest.json"]
    assert (c.status, c.detail) == ("modified", "does not match manifest_sha256")


# --- datasets verify ------------------------------------------------------------------------------

def test_verify_tells_intact_modified_and_unreadable(rad2_home, clip_factory):
    a = _dataset(clip_factory, name="a")
    b = _dataset(clip_factory, 4, name="b")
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
    line = _one_line_exit_2(runner.invoke(app, ["datasets", "verify", "b"]))
    assert "3 of 4 files in 1 version(s) failed verification" in line
    deep = runner.invoke(app, ["datasets", "verify", f"a@{a.version[:6]}", "--deep"])
    assert deep.exit_code == 0 and deep.stdout.count("content hash recomputed") == 3, deep.output
    _one_line_exit_2(runner.invoke(app, ["datasets", "verify", "nope"]))
    _one_line_exit_2(runner.invoke(app, ["datasets", "verify", "a:safety"]))


def test_verify_catches_a_swapped_version_hash(rad2_home, clip_factory):
    """Table hashes rewritten consistently but not the version: the version check catches it."""
    ds = _dataset(clip_factory)
    m = json.loads((ds.path / "manifest.json").read_text())
    m["table_hashes"]["map"] = "0" * 64
    (ds.path / "manifest.json").write_text(json.dumps(seal_manifest(m)))  # resealed: only the version check can tell
    got = {c.file: c for c in verify_datasets("d")}
    assert got["map.parquet"].status == "intact"  # bytes match, and the manifest's hash stands for them
    assert got["manifest.json"].status == "modified" and "version hash" in got["manifest.json"].detail


# --- plausibility bounds ---------------------------------------------------------------------------

def _with_map_value(clip, value: float):
    m = clip.map[0]
    xs = m.xs.copy()
    xs[3] = value
    return type(clip)(**{**clip.__dict__, "map": (MapElement(m.element_id, m.kind, xs, m.ys),) + clip.map[1:]})


def test_huge_map_coordinate_in_map_parquet_is_one_line(rad2_home, clip_factory):
    """1e304 is finite and used to overflow in sim/scene.py:_pieces; now the read refuses it."""
    ds = _dataset(clip_factory)
    t = pq.read_table(ds.path / "map.parquet")
    xs = t["xs"].to_pylist()
    xs[0][3] = 1e304
    write_table(t.set_column(t.column_names.index("xs"), "xs", pa.array(xs, t.schema.field("xs").type)),
                ds.path / "map.parquet")
    line = _one_line_exit_2(runner.invoke(app, ["sim", "run", "--dataset", "d", "--planner", "log_replay",
                                                "--record", "0"]))
    assert "clip c0" in line and "field xs" in line and "farther than 1e+07 m" in line


@pytest.mark.parametrize("change, field", [
    (lambda c: _with_map_value(c, c.x[0, 0] + 1.5 * MAX_ABS_COORD_M), "xs"),
    (lambda c: _with_map_value(c, 1e304), "xs"),
    (lambda c: c.length.__setitem__((1, 4), 31.0), "length"),
    (lambda c: c.width.__setitem__((0, 4), 0.0), "width"),
    (lambda c: c.vx.__setitem__((1, 4), 101.0), "vx"),
    (lambda c: c.yaw.__setitem__((1, 4), np.inf), "yaw"),
    (lambda c: c.x.__setitem__((1, 4), 2e7), "x"),
])
def test_bounds_refuse_naming_clip_and_field(clip_factory, change, field):
    c = clip_factory("c7")
    c = change(c) or c
    with pytest.raises(Rad2InputError) as e:
        validate_clip(c, file="f.parquet")
    assert (e.value.file, e.value.clip, e.value.field) == ("f.parquet", "c7", field)


def test_bounds_accept_far_but_plausible_frames(clip_factory):
    """A UTM-like frame (northing 5e6 m) and a 30 m box pass; the origin is the ego's first position."""
    c = clip_factory("utm")
    shift = lambda a: a + 5e6  # noqa: E731
    c = type(c)(**{**c.__dict__, "y": shift(c.y),
                   "map": tuple(MapElement(m.element_id, m.kind, m.xs, shift(m.ys)) for m in c.map)})
    c.length[1] = 30.0
    validate_clip(c)


def test_steps_of_a_track_must_increase(rad2_home, clip_factory):
    ds = _dataset(clip_factory, 1)
    p = ds.path / "tracks.parquet"
    t = pq.read_table(p)
    order = np.arange(t.num_rows)
    order[[10, 11]] = order[[11, 10]]  # two rows of the ego swapped: same values, steps out of order
    write_table(t.take(order), p)
    with pytest.raises(Rad2InputError, match="steps of a track are not increasing") as e:
        list(open_dataset("d"))
    assert (e.value.clip, e.value.field) == ("c0", "step")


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

