"""``rad2 ingest auto``: each path's format detected, one dataset per path and format, their
merge with --name; an unknown format is one line, exit 2, nothing written."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.data.store import list_datasets, open_dataset
from rad2cli.errors import Rad2InputError
from rad2cli.recipes.ingest import auto_plan, detect_formats

runner = CliRunner()


def test_formats_of_the_real_samples(shared_data):
    assert detect_formats(shared_data) == ["av2", "womd", "scenarionet"]
    assert detect_formats(shared_data / "av2") == ["av2"]  # forecasting + sensor: av2 reads both
    assert detect_formats(shared_data / "av2" / "sensor_logs") == ["av2-sensor"]
    assert detect_formats(next((shared_data / "av2" / "forecasting").iterdir())) == ["av2"]
    assert detect_formats(shared_data / "womd" / "womd_scenario_input.tfrecord") == ["womd"]
    assert detect_formats(shared_data / "scenarionet" / "nuscenes_0") == ["scenarionet"]


def test_names_of_the_datasets(tmp_path):
    for d in ("x/nus", "y/nus", "mixed"):
        (tmp_path / d).mkdir(parents=True)
    (tmp_path / "x/nus/s.pkl").write_bytes(b"")
    (tmp_path / "y/nus/s.pkl").write_bytes(b"")
    (tmp_path / "mixed/a.tfrecord").write_bytes(b"")
    (tmp_path / "mixed/scenario_1.parquet").write_bytes(b"")
    (tmp_path / "w.tfrecord-00000").write_bytes(b"")
    p = [tmp_path / "x/nus", tmp_path / "y/nus", tmp_path / "mixed", tmp_path / "w.tfrecord-00000"]
    assert [n for _, _, n in auto_plan(p)] == ["nus", "nus-2", "mixed-av2", "mixed-womd", "w"]
    assert [(s, n) for s, _, n in auto_plan(p[:2], "real")] == [("scenarionet", "real-nus"),
                                                               ("scenarionet", "real-nus-2")]
    assert auto_plan(p[3:], "real") == [("womd", p[3], "real")]  # a lone dataset takes the name itself
    (tmp_path / "idx").mkdir()
    (tmp_path / "idx/dataset_summary.pkl").write_bytes(b"")  # a ScenarioNet index alone is no scenario
    with pytest.raises(Rad2InputError, match="unknown log format.*idx"):
        detect_formats(tmp_path / "idx")


def test_ingest_auto_and_merge_every_real_sample(shared_data, rad2_home):
    res = runner.invoke(app, ["ingest", "auto", str(shared_data / "av2"), str(shared_data / "womd"),
                              str(shared_data / "scenarionet"), "--name", "real"])
    assert res.exit_code == 0, res.output
    parts = {ds.name: ds for ds in list_datasets() if ds.name != "real"}
    assert sorted(parts) == ["real-av2", "real-scenarionet", "real-womd"]
    assert {n: ds.manifest["source"]["name"] for n, ds in parts.items()} == {
        "real-av2": "av2", "real-scenarionet": "scenarionet", "real-womd": "womd"}
    real = open_dataset("real")
    assert sorted(real.manifest["parents"]) == sorted(ds.version_ref for ds in parts.values())
    assert len(real) == sum(len(ds) for ds in parts.values())
    assert real.clips_table.source.value_counts().to_dict() == {"scenarionet": 6, "av2": 1, "av2-sensor": 1, "womd": 1}
    for ds in parts.values():
        assert f"dataset {ds.ref}: {len(ds)} clips" in res.stdout
    assert f"dataset {real.ref}: {len(real)} clips" in res.stdout


def test_unknown_format_is_one_line_and_writes_nothing(shared_data, rad2_home, tmp_path):
    odd = tmp_path / "notes"
    odd.mkdir()
    (odd / "readme.txt").write_text("no logs here")
    res = runner.invoke(app, ["ingest", "auto", str(shared_data / "womd"), str(odd), "--name", "x"])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "unknown log format" in lines[0] and str(odd) in lines[0]
    assert list_datasets() == []  # the good path before it was not ingested either
