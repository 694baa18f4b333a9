"""Argoverse 2 motion-forecasting scenarios → clips: the real sample, a folder holding both
kinds of av2 log, the map file beside a scenario, and bad input (one line naming file, clip,
field). The sample is non-commercial data kept in ``../shared/data``; tests that need it skip
when it is absent. Corrupted copies are written only into pytest's tmp_path."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from source_records import need_sample, raises_one_line, shared_data

from rad2cli.data.sources import av2
from rad2cli.errors import Rad2InputError

SCENARIO_ID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
SENSOR_LOG_ID = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"


def test_the_real_sample_counts_and_map():
    (a,) = av2.read(need_sample("av2/forecasting", "av2"))
    assert a.clip_id == SCENARIO_ID and a.source == "av2"
    assert a.ego_track_id == "AV" and a.num_tracks == 58 and a.num_steps == 110
    assert a.map_of_kind("drivable_area") and a.map_of_kind("crosswalk") and a.map_of_kind("lane_boundary")


def test_av2_reads_forecasting_scenarios_and_sensor_logs():
    log = need_sample(f"av2/sensor_logs/{SENSOR_LOG_ID}", "av2 sensor-log")
    clips = list(av2.read(shared_data() / "av2"))
    assert sorted((c.source, c.clip_id) for c in clips) == [("av2", SCENARIO_ID), ("av2-sensor", SENSOR_LOG_ID)]
    assert [c.clip_id for c in av2.read(log / "annotations.feather")] == [SENSOR_LOG_ID]


# --- bad input ---------------------------------------------------------------------------


@pytest.fixture
def av2_copy(tmp_path) -> tuple[Path, Path]:
    src = next(need_sample("av2/forecasting", "av2").rglob("scenario_*.parquet")).parent
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    return next(dst.glob("scenario_*.parquet")), next(dst.glob("log_map_archive_*.json"))


def _rewrite_parquet(path: Path, edit) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    df = pq.read_table(path).to_pandas()
    pq.write_table(pa.Table.from_pandas(edit(df), preserve_index=False), path)


def test_av2_truncated_parquet(av2_copy):
    pq_file, _ = av2_copy
    pq_file.write_bytes(pq_file.read_bytes()[:5000])
    raises_one_line(av2.read, pq_file.parent, pq_file, "parquet")


def test_av2_missing_column(av2_copy):
    pq_file, _ = av2_copy
    _rewrite_parquet(pq_file, lambda df: df.drop(columns=["position_x"]))
    raises_one_line(av2.read, pq_file, pq_file, "field position_x")


def test_av2_nan_on_valid_step(av2_copy):
    pq_file, _ = av2_copy

    def poison(df):
        df.loc[df.index[(df.track_id == "AV") & (df.timestep == 30)], "position_y"] = np.nan
        return df

    _rewrite_parquet(pq_file, poison)
    raises_one_line(av2.read, pq_file, pq_file, "field position_y", "non-finite", "clip 0a1e6f0a")


def test_av2_short_clip_and_no_ego(av2_copy):
    pq_file, _ = av2_copy
    _rewrite_parquet(pq_file, lambda df: df[df.timestep < 40])
    raises_one_line(av2.read, pq_file, pq_file, "shorter than 5 s")
    shutil.copy(next(need_sample("av2/forecasting", "av2").rglob("scenario_*.parquet")), pq_file)
    _rewrite_parquet(pq_file, lambda df: df[df.track_id != "AV"])
    raises_one_line(av2.read, pq_file, pq_file, "ego track 'AV' not found")


def test_av2_corrupt_map_json(av2_copy):
    pq_file, map_file = av2_copy
    map_file.write_bytes(map_file.read_bytes()[:1000])
    raises_one_line(av2.read, pq_file.parent, map_file, "JSON")
    map_file.unlink()
    raises_one_line(av2.read, pq_file.parent, pq_file, "log_map_archive")


def test_the_map_beside_a_scenario_is_its_own_or_the_only_one(av2_copy):
    """The map named after the scenario wins; else the single map in the folder; two
    others are ambiguous (one line naming the scenario file)."""
    pq_file, map_file = av2_copy
    other = pq_file.parent / "log_map_archive_other.json"
    shutil.copy(map_file, other)
    assert av2.read_scenario(pq_file, map_file).clip_id == SCENARIO_ID
    assert [c.clip_id for c in av2.read(pq_file)] == [SCENARIO_ID]  # its own map, the other ignored
    renamed = map_file.rename(pq_file.parent / "log_map_archive_renamed.json")
    with pytest.raises(Rad2InputError, match="expected one log_map_archive") as e:
        list(av2.read(pq_file))
    assert str(e.value.file) == str(pq_file)
    other.unlink()
    (via_read,) = av2.read(pq_file)
    assert len(av2.read_scenario(pq_file, renamed).map) == len(via_read.map)
