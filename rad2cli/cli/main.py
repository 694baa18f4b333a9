"""``rad2``: the top-level Typer app. Command modules import heavy libraries lazily."""

from __future__ import annotations

from typing import Optional

import typer

from rad2cli import __version__
from rad2cli.cli import datasets, ingest, runs
from rad2cli.cli.common import Rad2Group

app = typer.Typer(
    cls=Rad2Group,
    help="rad2: closed-loop RL of driving planners (RAD-2). Data lives in ./datasets and ./runs (or $RAD2_HOME).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool):
    if value:
        typer.echo(f"rad2 {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Optional[bool] = typer.Option(None, "--version", callback=_version, is_eager=True, help="Show the version and exit."),
):
    pass


app.add_typer(ingest.app, name="ingest")
app.add_typer(datasets.app, name="datasets")
app.add_typer(runs.app, name="runs")

for _mod in ("sim", "pretrain", "evaluate", "view", "demo"):
    try:
        __import__(f"rad2cli.cli.{_mod}")
    except ModuleNotFoundError as _e:  # a command module not written yet
        if _e.name != f"rad2cli.cli.{_mod}":
            raise
    else:
        import sys as _sys

        _sys.modules[f"rad2cli.cli.{_mod}"].register(app)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
