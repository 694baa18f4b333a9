"""``rad2``: the top-level Typer app. Command modules import heavy libraries lazily."""

from __future__ import annotations


import typer

from rad2cli import __version__
from rad2cli.cli import ablate, curate, datasets, demo, evaluate, ingest, pretrain, rl, runs, sim, view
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
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, metavar="",
                                 help="Show the version and exit."),
):
    pass


app.add_typer(ingest.app, name="ingest")
app.add_typer(datasets.app, name="datasets")
app.add_typer(runs.app, name="runs")

for _mod in (sim, pretrain, curate, rl, evaluate, ablate, view, demo):
    _mod.register(app)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
