"""WOMD scenario TFRecords → clips: the TFRecord framing and its CRC-32C (the wheel and the
pure-Python fallback), records built byte by byte, the real sample, traffic signals from
``dynamic_map_states``, and bad input (one line naming file, record, clip, field)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from source_records import (
    ARROW_GO,
    CAUTION,
    GO,
    STOP,
    need_sample,
    raises_one_line,
    scenario_record,
    tfrecord,
    womd_with_signals,
)
from typer.testing import CliRunner

from rad2cli.data.sources import womd


def test_crc32c_known_answer():
    assert womd.crc32c(b"123456789") == 0xE3069283


def test_crc32c_wheel_and_fallback_agree():
    assert womd.crc32c_python(b"123456789") == 0xE3069283
    data = np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes()
    assert womd.crc32c(data) == womd.crc32c_python(data)
    assert womd.crc32c(b"") == womd.crc32c_python(b"") == 0


def test_crc_fallback_when_the_wheel_is_missing(monkeypatch, tmp_path):
    monkeypatch.setattr(womd, "_google_crc32c", None)
    assert womd.crc32c(b"123456789") == 0xE3069283
    path = tmp_path / "one.tfrecord"
    path.write_bytes(tfrecord(scenario_record()))
    assert len(list(womd.read(path))) == 1


def test_womd_synthetic_records_decode(tmp_path):
    path = tmp_path / "two.tfrecord-00000-of-00001"
    path.write_bytes(tfrecord(scenario_record(), scenario_record(sdc=1, packed_times=False)))
    clips = list(womd.read(tmp_path))
    assert [c.ego_track_id for c in clips] == ["100", "101"]
    c = clips[0]
    assert c.num_steps == 60 and c.duration_s == pytest.approx(5.9)
    assert c.x[0, 10] == pytest.approx(5.0) and c.length[0, 0] == pytest.approx(4.0)
    assert {m.kind for m in c.map} == {"lane_center", "crosswalk", "route"}
    cw = c.map_of_kind("crosswalk")[0]
    assert cw.xs[0] == cw.xs[-1] and cw.xs.size == 5


def test_the_real_sample_counts_and_map():
    (w,) = womd.read(need_sample("womd", "womd"))
    assert w.num_tracks == 257 and w.num_steps == 91 and w.ego_index == 256
    assert (w.kinds == "vehicle").sum() == 189 and (w.kinds == "pedestrian").sum() == 68
    assert not w.map_of_kind("drivable_area") and w.map_of_kind("road_edge")


def test_womd_lane_states_become_signals():
    clip = womd.read_scenario(womd_with_signals())
    got = {s.signal_id: s for s in clip.signals}
    assert sorted(got) == ["7", "8", "9"]
    s7, s8, s9 = got["7"], got["8"], got["9"]
    assert (s7.lane_id, s7.stop_x, s7.stop_y) == ("lane_center_7", 30.0, 0.0)
    assert s7.state.tolist() == [STOP] * 40 + [CAUTION] * 10 + [GO] * 41
    assert s8.lane_id == "lane_center_8" and s8.state.tolist() == [0] * 20 + [ARROW_GO] * 71
    assert s8.classes().tolist() == [0] * 20 + [3] * 71  # an arrow counts as its colour
    assert s9.lane_id == "" and s9.state.tolist() == [0] * 60 + [STOP] + [0] * 30  # lane not in the map


# --- bad input -----------------------------------------------------------------------------

def test_womd_truncated_record(tmp_path):
    src = need_sample("womd", "womd") / "womd_scenario_input.tfrecord"
    path = tmp_path / "cut.tfrecord"
    path.write_bytes(src.read_bytes()[:-100])
    raises_one_line(womd.read, path, path, "truncated", "record 0")
    path.write_bytes(tfrecord(scenario_record()) + tfrecord(scenario_record())[:30])
    raises_one_line(womd.read, path, path, "truncated", "record 1")


def test_womd_corrupt_payload_and_bad_protobuf(tmp_path):
    data = bytearray((need_sample("womd", "womd") / "womd_scenario_input.tfrecord").read_bytes())
    data[5000] ^= 0xFF
    path = tmp_path / "flip.tfrecord"
    path.write_bytes(bytes(data))
    raises_one_line(womd.read, path, path, "CRC", "record 0")
    path.write_bytes(tfrecord(b"\x0a\xff\xff\x01abc"))  # length-delimited field running past the end
    raises_one_line(womd.read, path, path, "protobuf", "record 0")


def test_womd_nan_short_and_no_ego(tmp_path):
    path = tmp_path / "bad.tfrecord"
    path.write_bytes(tfrecord(scenario_record(nan_at=(1, 7))))
    raises_one_line(womd.read, path, path, "field center_x", "clip synthetic-scenario")
    path.write_bytes(tfrecord(scenario_record(num_steps=30)))
    raises_one_line(womd.read, path, path, "shorter than 5 s")
    path.write_bytes(tfrecord(scenario_record(sdc=5)))
    raises_one_line(womd.read, path, path, "sdc_track_index")


def test_cli_no_verify_crc(tmp_path, rad2_home):
    from rad2cli.cli.main import app

    record = bytearray(tfrecord(scenario_record()))
    record[-1] ^= 0xFF  # the payload's stored CRC is wrong; the payload itself is intact
    path = tmp_path / "badcrc.tfrecord"
    path.write_bytes(bytes(record))
    runner = CliRunner()
    res = runner.invoke(app, ["ingest", "womd", str(path), "--name", "w"])
    assert res.exit_code == 2 and "CRC" in res.stderr and "record 0" in res.stderr
    assert not (rad2_home / "datasets" / "w").exists()
    res = runner.invoke(app, ["ingest", "womd", str(path), "--name", "w", "--no-verify-crc"])
    assert res.exit_code == 0, res.output
    (manifest,) = (rad2_home / "datasets" / "w").glob("*/manifest.json")
    assert json.loads(manifest.read_text())["source"]["params"]["verify_crc"] is False
