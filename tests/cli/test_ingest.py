"""``rad2cli/cli/ingest.py``: each ``rad2 ingest`` subcommand hands its source, path, name and
options to the ingest recipe (stood in for) and prints the dataset line; a missing ``--name``
is a usage error, exit 2. (Real ingests: tests/recipes/test_ingest.py, tests/cli/test_cli.py.)"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app

runner = CliRunner()


class _DS(SimpleNamespace):
    def __len__(self):
        return self.n


def _ds(name, n=3):
    return _DS(ref=f"{name}@v1", path=Path("/d") / name, n=n)


@pytest.fixture
def calls(stand_in):
    seen = []
    stand_in("rad2cli.recipes.ingest.ingest_synthetic",
                        lambda name, clips, seed, **kw: seen.append(("synthetic", name, clips, seed, kw)) or (_ds(name), "ing-1"))
    stand_in("rad2cli.recipes.ingest.ingest_path",
                        lambda source, path, name, **kw: seen.append((source, path, name, kw)) or (_ds(name), "ing-2"))

    def auto(paths, name, **kw):
        seen.append(("auto", paths, name, kw))
        parts = [(_ds(f"{name}-{p.name}"), f"ing-{i}") for i, p in enumerate(paths)]
        return parts, (_ds(name, 6), "merge-1") if name and len(paths) > 1 else None
    stand_in("rad2cli.recipes.ingest.ingest_auto", auto)
    return seen


def _strip(kw):
    return {k: v for k, v in kw.items() if k != "on_event"}


def test_synthetic_defaults_and_options(calls):
    res = runner.invoke(app, ["ingest", "synthetic"])
    assert res.exit_code == 0, res.output
    assert calls[-1][:4] == ("synthetic", "demo", 512, 0) and _strip(calls[-1][4]) == {"workers": 2}
    assert "dataset demo@v1: 3 clips at /d/demo  (run ing-1)" in res.stdout
    res = runner.invoke(app, ["ingest", "synthetic", "--clips", "5", "--seed", "2", "--name", "s", "--workers", "1"])
    assert calls[-1][:4] == ("synthetic", "s", 5, 2) and _strip(calls[-1][4]) == {"workers": 1}


@pytest.mark.parametrize("cmd,extra,kw", [
    ("av2", [], {}),
    ("av2-sensor", [], {}),
    ("scenarionet", [], {}),
    ("womd", [], {"verify_crc": True}),
    ("womd", ["--no-verify-crc"], {"verify_crc": False}),
])
def test_each_source_reaches_ingest_path(calls, tmp_path, cmd, extra, kw):
    res = runner.invoke(app, ["ingest", cmd, str(tmp_path), "--name", "x", *extra])
    assert res.exit_code == 0, res.output
    source, path, name, got = calls[-1]
    assert (source, path, name, _strip(got)) == (cmd, tmp_path, "x", kw)
    assert "dataset x@v1" in res.stdout


def test_auto_prints_each_part_and_the_merge(calls, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    res = runner.invoke(app, ["ingest", "auto", str(a), str(b), "--name", "all", "--no-verify-crc"])
    assert res.exit_code == 0, res.output
    assert calls[-1][:3] == ("auto", [a, b], "all") and _strip(calls[-1][3]) == {"verify_crc": False}
    lines = [line for line in res.stdout.splitlines() if line.startswith("dataset ")]
    assert [line.split(":")[0] for line in lines] == ["dataset all-a@v1", "dataset all-b@v1", "dataset all@v1"]


def test_a_path_source_needs_a_name(calls, tmp_path):
    res = runner.invoke(app, ["ingest", "av2", str(tmp_path)])
    assert res.exit_code == 2 and "--name" in res.stderr and calls == []
