"""Running ``rad2`` in-process for the CLI tests: ``rad2(*args)`` and the one error line."""

from __future__ import annotations

from typer.testing import CliRunner

from rad2cli.cli.main import app

runner = CliRunner()


def rad2(*args):
    """``rad2 ARGS`` through typer's CliRunner (each argument as text)."""
    return runner.invoke(app, [str(a) for a in args])


def err_line(res) -> str:
    """The single non-blank line a refused command writes to stderr (asserted single)."""
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    return lines[0]
