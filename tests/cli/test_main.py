"""``rad2cli/cli/main.py``: the top-level app registers every command, each with a one-line
summary; ``--help`` is instant (heavy libraries stay lazy); ``--version`` is a flag."""

from __future__ import annotations

import subprocess
import sys

import typer
from typer.testing import CliRunner

from rad2cli import __version__
from rad2cli.cli.common import COMMAND_ORDER
from rad2cli.cli.main import app

runner = CliRunner()
SUMMARY_MAX = 64  # characters: one row beside the command name in an 80-column terminal


def _root():
    group = typer.main.get_command(app)
    return group, typer.Context(group, info_name="rad2")


def _summary(cmd) -> str:
    """What the help panel shows beside the command: short_help, else the first paragraph."""
    text = cmd.short_help or (cmd.help or "").strip().split("\n\n")[0]
    return " ".join(text.split())


def test_every_command_of_the_pipeline_is_registered_in_order():
    group, ctx = _root()
    assert group.list_commands(ctx) == list(COMMAND_ORDER)


def test_help_is_instant():
    """``--help`` imports none of the heavy libraries (what keeps it instant; a wall-clock
    bound here would fail on a busy machine, not on a slow import)."""
    out = subprocess.run([sys.executable, "-m", "rad2cli.cli.main", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "ingest" in out.stdout
    probe = subprocess.run([sys.executable, "-c", "import sys, rad2cli.cli.main; "
                            "print(','.join(m for m in ('torch','pyarrow','cv2','rerun','pandas') if m in sys.modules))"],
                           capture_output=True, text=True)
    assert probe.stdout.strip() == ""


def test_no_arguments_shows_the_help():
    res = runner.invoke(app, [])
    assert "Usage" in res.output and "ingest" in res.output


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
    assert res.exit_code == 0 and res.stdout == f"rad2 {__version__}\n"
