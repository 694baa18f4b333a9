"""Hostile dataset, run and version names, and symlinks that point out of $RAD2_HOME:
refused with one line (CLI exit 2), nothing read or written outside."""

from __future__ import annotations

import os

import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app
from rad2cli.data.store import list_datasets, open_dataset, write_dataset
from rad2cli.errors import Rad2InputError
from rad2cli.paths import MAX_NAME_CHARS, check_name, is_inside
from rad2cli.tracking.runs import find_run, list_runs, start_run

runner = CliRunner()

BAD_NAMES = ["", "..", "../x", "a/..", "a/b", "/abs", "a\\b", "a\x00b", "\x00", "x\n", "a b", ".hidden", "-flag",
             "x" * (MAX_NAME_CHARS + 1), "é", "a" * 5000]


def _one_error_line(res) -> str:
    assert res.exit_code == 2, (res.exit_code, res.stdout, res.stderr, res.exception)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    return lines[0]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_check_name_refuses_hostile_names(name):
    with pytest.raises(Rad2InputError) as e:
        check_name(name, "dataset")
    assert "\n" not in str(e.value) and "dataset" in str(e.value)


@pytest.mark.parametrize("name", ["a", "demo", "x.y-z_1", "A" * MAX_NAME_CHARS, "20261216-155926-ingest-4312"])
def test_check_name_accepts_plain_names(name):
    assert check_name(name, "run") == name


def test_non_string_name_refused():
    with pytest.raises(Rad2InputError, match="not a string"):
        check_name(None, "dataset")


@pytest.mark.parametrize("name", ["../evil", "a/b", "a\x00b", "x" * 300])
def test_cli_refuses_hostile_names_in_one_line(rad2_home, name):
    for args in (["datasets", "show", name], ["runs", "show", name],
                 ["ingest", "synthetic", "--clips", "1", "--name", name], ["datasets", "show", f"ok@{name}"]):
        line = _one_error_line(runner.invoke(app, args))
        assert "invalid" in line
    assert not (rad2_home / "datasets").exists() or not any((rad2_home / "datasets").glob("*/*"))
    assert not (rad2_home / "runs").exists() or not [p for p in (rad2_home / "runs").iterdir() if p.name != ".staging"]


def test_write_dataset_refuses_hostile_name(tmp_path, clip_factory):
    with pytest.raises(Rad2InputError, match="invalid dataset name"):
        write_dataset("../outside", [clip_factory()], source="test", root=tmp_path / "datasets")
    assert not (tmp_path / "outside").exists()


@pytest.fixture
def outside(tmp_path):
    """A folder beside $RAD2_HOME (``tmp_path/home``) that links may point to."""
    d = tmp_path / "outside"
    d.mkdir()
    return d


@pytest.fixture
def home(tmp_path, monkeypatch):
    h = tmp_path / "home"
    h.mkdir()
    monkeypatch.setenv("RAD2_HOME", str(h))
    return h


def _real_dataset(root, clip_factory, name="x"):
    return write_dataset(name, [clip_factory()], source="test", root=root)


def test_symlinked_dataset_outside_home_refused(home, outside, clip_factory):
    ds = _real_dataset(outside / "datasets", clip_factory)  # a valid dataset, but outside the home
    (home / "datasets").mkdir()
    os.symlink(outside / "datasets" / "x", home / "datasets" / "x")
    with pytest.raises(Rad2InputError, match="points outside"):
        open_dataset("x")
    with pytest.raises(Rad2InputError, match="points outside"):
        open_dataset(f"x@{ds.version}")
    line = _one_error_line(runner.invoke(app, ["datasets", "show", "x"]))
    assert "points outside" in line and "dataset" in line
    assert list_datasets() == []  # not listed either
    res = runner.invoke(app, ["datasets", "ls"])
    assert res.exit_code == 0 and ds.version not in res.stdout
    # nothing may be written through the link
    with pytest.raises(Rad2InputError, match="points outside"):
        write_dataset("x", [clip_factory("c9")], source="test")
    assert sorted(p.name for p in (outside / "datasets" / "x").iterdir()) == [ds.version]


def test_symlinked_version_outside_home_refused(home, outside, clip_factory):
    ds = _real_dataset(outside / "datasets", clip_factory)
    (home / "datasets" / "x").mkdir(parents=True)
    os.symlink(ds.path, home / "datasets" / "x" / ds.version)
    with pytest.raises(Rad2InputError, match="points outside"):
        open_dataset("x")
    _one_error_line(runner.invoke(app, ["datasets", "show", "x"]))


def test_symlink_inside_home_still_works(home, clip_factory):
    ds = _real_dataset(home / "datasets", clip_factory, name="real")
    os.symlink(home / "datasets" / "real", home / "datasets" / "alias")
    assert open_dataset("alias").version == ds.version
    # a datasets folder that is itself a link (another disk) is fine: only what it holds is checked
    assert is_inside(home / "datasets" / "alias", home / "datasets")


def test_symlinked_run_outside_home_refused(home, outside):
    with start_run("ingest test", root=outside / "runs", argv=["rad2"]) as run:
        rid = run.id
    (home / "runs").mkdir()
    os.symlink(outside / "runs" / rid, home / "runs" / rid)
    with pytest.raises(Rad2InputError, match="points outside"):
        find_run(rid)
    line = _one_error_line(runner.invoke(app, ["runs", "show", rid]))
    assert "points outside" in line
    # by prefix it is not found either, and `runs ls` does not list it
    with pytest.raises(Rad2InputError, match="unknown run"):
        find_run(rid[:10])
    assert list_runs() == []


def test_symlink_loop_refused(home):
    (home / "datasets").mkdir()
    os.symlink(home / "datasets" / "loop", home / "datasets" / "loop")
    with pytest.raises(Rad2InputError):
        open_dataset("loop")
    _one_error_line(runner.invoke(app, ["datasets", "show", "loop"]))


@pytest.mark.parametrize("subset", ["../x", "safety/../../x", "a/b/c", "Safety", "safety\n", "safety\x00", "s" * 40,
                                    "/safety", "safety/"])
def test_hostile_subset_names_refused(home, clip_factory, subset):
    from rad2cli.data.store import check_subset_name

    with pytest.raises(Rad2InputError, match="invalid subset name"):
        check_subset_name(subset)
    _real_dataset(home / "datasets", clip_factory)
    line = _one_error_line(runner.invoke(app, ["datasets", "show", f"x:{subset}"]))
    assert "invalid subset name" in line
