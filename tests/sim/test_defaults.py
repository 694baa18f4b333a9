"""The simulation defaults shared by every stage: the paper's values, in a module the CLI
can read without loading the simulator."""

from __future__ import annotations

import ast
from pathlib import Path

from rad2cli.sim import defaults


def test_values_and_who_uses_them():
    from rad2cli.sim.env import EnvConfig

    assert defaults.H_REUSE == 8 and defaults.AGENTS == "log"
    assert EnvConfig().h_reuse == defaults.H_REUSE and EnvConfig().agents == defaults.AGENTS


def test_the_module_imports_nothing():
    tree = ast.parse(Path(defaults.__file__).read_text())
    assert not [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]
