"""``rad2cli/cli/datasets.py``: ``rad2 datasets ls | show`` on a tiny synthetic dataset (counts
and clip rows), ``merge`` and ``verify`` handing over to their recipes (stood in for); a failed
verification is one line naming the first bad file, exit 2."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.data.verify import FileCheck

runner = CliRunner()


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    from rad2cli.recipes.ingest import ingest_synthetic

    h = tmp_path_factory.mktemp("home")
    mp = pytest.MonkeyPatch()
    mp.setenv("RAD2_HOME", str(h))
    ds, run_id = ingest_synthetic("tiny", 4, 3, workers=1)
    yield SimpleNamespace(path=h, ds=ds, run_id=run_id)
    mp.undo()


def test_ls_lists_the_version_with_its_counts(home, monkeypatch):
    monkeypatch.setenv("RAD2_HOME", str(home.path))
    res = runner.invoke(app, ["datasets", "ls"])
    assert res.exit_code == 0, res.output
    row = next(line for line in res.stdout.splitlines() if " tiny " in line)
    assert home.ds.version in row and " 4 " in row and "synthetic" in row and home.run_id in row


def test_show_prints_counts_mix_and_one_row_per_clip(home, monkeypatch):
    monkeypatch.setenv("RAD2_HOME", str(home.path))
    res = runner.invoke(app, ["datasets", "show", "tiny", "--clips"])
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert out.startswith(f"{home.ds.ref}  ") and "created " in out and f"by run {home.run_id}" in out
    assert "rows: 4 clips," in out and "no traffic signals recorded" in out  # synthetic data has no signals
    assert sum(f"syn-3-0000{i}" in out for i in range(4)) == 4 and "syn-3-00004" not in out
    res = runner.invoke(app, ["datasets", "show", "tiny"])
    assert "syn-3-00000" not in res.stdout  # clip rows only with --clips


def test_merge_hands_over_refs_and_name(stand_in):
    seen = []

    class DS(SimpleNamespace):
        def __len__(self):
            return 7

    def fake(refs, name, **kw):
        seen.append((refs, name))
        return DS(ref="m@v1", path=Path("/d/m"), manifest={"parents": ["a@1", "b@2"], "merge": {"renamed_clips": 2}}), "mg-1"

    stand_in("rad2cli.recipes.ingest.merge_datasets", fake)
    res = runner.invoke(app, ["datasets", "merge", "a", "b:safety/eval", "--name", "m"])
    assert res.exit_code == 0, res.output
    assert seen == [(["a", "b:safety/eval"], "m")]
    assert "dataset m@v1: 7 clips from 2 parents (2 clip ids namespaced) at /d/m  (run mg-1)" in res.stdout


def test_verify_intact_and_a_failure(stand_in):
    checks = [FileCheck("t@v1", "clips.parquet", "intact", "bytes", 0.01),
              FileCheck("t@v1", "map.parquet", "intact", "bytes", 0.02)]
    seen = []
    stand_in("rad2cli.data.verify.verify_datasets", lambda ref, deep: seen.append((ref, deep)) or checks)
    res = runner.invoke(app, ["datasets", "verify", "t", "--deep"])
    assert res.exit_code == 0 and seen == [("t", True)], res.output
    assert "2 files in 1 version(s) intact" in res.stdout
    checks[1] = FileCheck("t@v1", "map.parquet", "modified", "sha256 differs", 0.02)
    res = runner.invoke(app, ["datasets", "verify"])
    assert res.exit_code == 2 and seen[-1] == (None, False)
    assert res.stderr.strip() == ("error: 1 of 2 files in 1 version(s) failed verification; first: modified "
                                  "(sha256 differs) (file t@v1/map.parquet)")
