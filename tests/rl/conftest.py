"""Fixtures of the RL tests: a tiny curated dataset on the shared tiny chain."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from rad2cli.cli.main import app

runner = CliRunner()


@pytest.fixture(scope="session")
def curated(tiny_chain):
    import os

    home = tiny_chain["home"]
    old = os.environ.get("RAD2_HOME")
    os.environ["RAD2_HOME"] = str(home)
    try:
        res = runner.invoke(app, ["curate", "--dataset", "tiny", "--generator", tiny_chain["pretrain"], "--rollouts", "3",
                                  "-M", "6", "-K", "2", "--eval-clips", "2", "--std-threshold", "0", "--rho-min",
                                  "0.999", "--rho-max", "1.001", "--name", "rlcur"])
        assert res.exit_code == 0, res.output
    finally:
        if old is None:
            os.environ.pop("RAD2_HOME")
        else:
            os.environ["RAD2_HOME"] = old
    return {**tiny_chain, "curated": "rlcur"}
