"""``rad2cli/cli/common.py``: the top-level group lists commands in the order a user runs them,
turns bad input into one line and exit 2, Ctrl-C into exit 130; the console's width."""

from __future__ import annotations

import io
import os
import signal
import sys
import time

import typer
from typer.testing import CliRunner

from rad2cli.cli.common import COMMAND_ORDER, LOG_WIDTH, Rad2Group, console
from rad2cli.cli.main import app
from rad2cli.errors import Rad2InputError

runner = CliRunner()


def _root(typer_app: typer.Typer = app):
    group = typer.main.get_command(typer_app)
    return group, typer.Context(group, info_name="rad2")


def test_commands_follow_the_pipeline_order():
    group, ctx = _root()
    names = group.list_commands(ctx)
    assert set(names) >= {"ingest", "datasets", "pretrain", "eval", "sim", "view", "runs", "demo"}
    known = [n for n in names if n in COMMAND_ORDER]
    assert known == sorted(known, key=COMMAND_ORDER.index)
    assert names[: len(known)] == known  # commands outside the list come last
    # The rendered help lists them in that order too.
    out = runner.invoke(app, ["--help"], env={"COLUMNS": "100"}).stdout
    rows = [line.split()[1] for line in out.splitlines() if line.startswith("│ ") and line.split()[1] in names]
    assert rows == names


def test_order_skips_missing_commands_and_puts_unknown_ones_last():
    toy = typer.Typer(cls=Rad2Group)
    for name in ("zeta", "demo", "sim", "extra", "ingest", "eval"):
        toy.command(name)(lambda: None)
    group, ctx = _root(toy)
    assert group.list_commands(ctx) == ["ingest", "eval", "sim", "demo", "zeta", "extra"]


def _toy(fn) -> typer.Typer:
    toy = typer.Typer(cls=Rad2Group)
    toy.command("go")(fn)
    toy.command("other")(lambda: None)  # two commands: "go" stays a subcommand
    return toy


def test_bad_input_is_one_line_on_stderr_and_exit_2():
    def go():
        raise Rad2InputError("no such\nthing", file="a.parquet", clip="c1", field="x")

    res = runner.invoke(_toy(go), ["go"])
    assert res.exit_code == 2 and res.stdout == ""
    assert res.stderr == "error: no such thing (file a.parquet, clip c1, field x)\n"


def test_ctrl_c_and_sigterm_are_exit_130_and_the_handler_is_restored():
    def go():
        assert signal.getsignal(signal.SIGTERM) is not before  # SIGTERM is a KeyboardInterrupt inside
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # never reached: the signal interrupts

    before = signal.getsignal(signal.SIGTERM)
    res = runner.invoke(_toy(go), ["go"])
    assert res.exit_code == 130 and res.stderr == "interrupted\n"
    assert signal.getsignal(signal.SIGTERM) is before


def test_other_errors_are_not_swallowed():
    def go():
        raise ValueError("a bug")

    res = runner.invoke(_toy(go), ["go"])
    assert res.exit_code == 1 and isinstance(res.exception, ValueError)


def test_console_off_a_terminal_is_log_wide_and_does_not_wrap(monkeypatch):
    monkeypatch.setattr(sys, "stdout", io.StringIO())
    con = console()
    assert LOG_WIDTH == 400 and con.width == LOG_WIDTH and con.soft_wrap
    con.print("x" * 500)
    assert sys.stdout.getvalue() == "x" * 500 + "\n"  # one line, not wrapped at 400
    assert console(stderr=True).file is sys.stderr
