"""Shared CLI plumbing: the console, error handling and the group class."""

from __future__ import annotations

import signal
import sys

import typer
from typer.core import TyperGroup


def console(stderr: bool = False):
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    # Not a terminal (pipes, CI, logs): tables up to LOG_WIDTH columns print whole, and
    # text lines are never wrapped (soft_wrap), so a log holds complete rows.
    tty = stream.isatty()
    return Console(stderr=stderr, highlight=False, width=None if tty else LOG_WIDTH, soft_wrap=not tty)


LOG_WIDTH = 400
"""Console width when the output is not a terminal (Rich would otherwise assume 80)."""


def _sigterm(signum, frame):
    raise KeyboardInterrupt


COMMAND_ORDER = ("ingest", "datasets", "pretrain", "curate", "rl", "eval", "ablate", "sim", "view", "runs", "demo")
"""Top-level commands in the order a user runs them (``rad2 --help`` lists them so)."""


class Rad2Group(TyperGroup):
    """Top-level group: bad input -> one line on stderr, exit 2; Ctrl-C -> exit 130."""

    def list_commands(self, ctx):
        """Registered commands in :data:`COMMAND_ORDER`; names not in it follow, in
        registration order (unregistered names in the order are skipped)."""
        names = super().list_commands(ctx)
        rank = {name: i for i, name in enumerate(COMMAND_ORDER)}
        return sorted(names, key=lambda name: rank.get(name, len(rank)))

    def invoke(self, ctx):
        from rad2cli.errors import Rad2InputError

        try:
            prev = signal.signal(signal.SIGTERM, _sigterm)
        except ValueError:  # not the main thread (e.g. some test runners)
            prev = None
        try:
            return super().invoke(ctx)
        except Rad2InputError as e:
            typer.echo(f"error: {e}", err=True)
            ctx.exit(2)
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            ctx.exit(130)
        finally:
            if prev is not None:
                signal.signal(signal.SIGTERM, prev)
