"""The execution options (--backend, --ray-address, --workers, --device) come from one
source, ``backends.Execution``: every command lists them with the field's docstring, a
field added to Execution is an option, and the values given reach the command."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import pytest
import typer
from typer.testing import CliRunner

from rad2cli.backends import Execution
from rad2cli.cli.config_options import execution_parameters, given, option_name, with_parameters
from rad2cli.cli.main import app
from rad2cli.config_files import field_docs

runner = CliRunner()

ALL = tuple(f.name for f in dataclasses.fields(Execution))
COMMANDS = {  # command: the Execution fields it takes (a new field: every command but those taking only device)
    ("eval",): ALL,
    ("curate",): ALL,
    ("rl",): ALL,
    ("sim", "run"): tuple(n for n in ALL if n != "device"),
    ("ablate",): tuple(n for n in ALL if n != "device"),
    ("demo",): ("device",),
    ("pretrain",): ("device",),
}


def _flat_help(*cmd) -> str:
    res = runner.invoke(app, [*cmd, "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    return " ".join(res.output.replace("│", " ").split())  # rich's box and line wrapping out


@pytest.mark.parametrize("cmd", list(COMMANDS), ids=" ".join)
def test_every_command_lists_the_execution_fields_with_their_docstrings(cmd):
    help_ = _flat_help(*cmd)
    docs = field_docs(Execution)
    for name in COMMANDS[cmd]:
        assert option_name(name) in help_, (cmd, name)
        assert docs[name] and docs[name] in help_, (cmd, name)
    for name in set(ALL) - set(COMMANDS[cmd]):
        assert docs[name] not in help_, (cmd, name)


def test_ablate_and_pretrain_add_their_own_sentence_and_keep_the_defaults():
    ablate = _flat_help("ablate")
    assert "Here: where the cells run (local: one after the other; ray: one task per cell × seed). (default: local)" \
        in ablate
    assert "A resumed run keeps its own unless given. (default: cpu)" in _flat_help("pretrain")


@dataclass(frozen=True)
class Wider(Execution):
    """Execution with a field added today."""

    gpus_per_worker: int = 0
    """GPUs each Ray worker asks for (count)."""


def test_a_field_added_to_execution_is_an_option_that_reaches_the_command():
    got = {}

    def cmd(**execution):
        got.update(given(Wider, execution))

    one = typer.Typer()
    one.command()(with_parameters(cmd, execution_parameters(cls=Wider, skip=("device",))))
    help_ = " ".join(runner.invoke(one, ["--help"], env={"COLUMNS": "200"}).output.replace("│", " ").split())
    assert "--gpus-per-worker" in help_ and "GPUs each Ray worker asks for (count). (default: 0)" in help_
    assert "--backend" in help_ and "--device" not in help_
    res = runner.invoke(one, ["--gpus-per-worker", "2", "--workers", "3"])
    assert res.exit_code == 0, res.output
    assert got == {"gpus_per_worker": 2, "workers": 3}  # only what was given
    assert Wider(**got) == Wider(workers=3, gpus_per_worker=2)


@pytest.mark.parametrize("args,needle", [
    (["sim", "run", "--dataset", "nope", "--backend", "dask"], "--backend must be one of local, ray, not 'dask'"),
    (["sim", "run", "--dataset", "nope", "--workers", "0"], "--workers must be at least 1"),
    (["eval", "nope", "--device", "tpu"], "--device must be"),
    (["curate", "--dataset", "d", "--generator", "g", "--ray-address", "auto"], "--ray-address needs --backend ray"),
    (["demo", "--device", "gpu0"], "--device must be"),
    (["pretrain", "--dataset", "d", "--device", "tpu"], "--device must be"),
])
def test_the_values_given_reach_the_checks(tmp_path, monkeypatch, args, needle):
    monkeypatch.setenv("RAD2_HOME", str(tmp_path))
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    assert needle in res.stderr and not list(tmp_path.glob("runs/*"))  # refused before any run starts
