"""``rad2 --help`` reads like the pipeline: commands in the order a user runs them, each
with a one-line summary; ``--version`` is a flag without a type label."""

from __future__ import annotations

import typer
from typer.testing import CliRunner

from rad2cli.cli.common import COMMAND_ORDER, Rad2Group
from rad2cli.cli.main import app

runner = CliRunner()
SUMMARY_MAX = 64  # characters: one row beside the command name in an 80-column terminal


def _root(typer_app: typer.Typer = app):
    group = typer.main.get_command(typer_app)
    return group, typer.Context(group, info_name="rad2")


def _summary(cmd) -> str:
    """What the help panel shows beside the command: short_help, else the first paragraph."""
    text = cmd.short_help or (cmd.help or "").strip().split("\n\n")[0]
    return " ".join(text.split())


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


def test_every_command_has_a_one_line_summary():
    group, ctx = _root()
    for name in group.list_commands(ctx):
        summary = _summary(group.get_command(ctx, name))
        assert summary, f"{name} has no help"
        assert len(summary) <= SUMMARY_MAX, (name, summary)
        assert summary[0].isupper() and summary.endswith("."), (name, summary)


def test_version_is_a_flag_without_a_type_label():
    out = runner.invoke(app, ["--help"], env={"COLUMNS": "100"}).stdout
    row = next(line for line in out.splitlines() if "--version" in line)
    assert "<" not in row and "Show the version" in row
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.stdout.startswith("rad2 ")
