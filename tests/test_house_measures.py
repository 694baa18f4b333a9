"""The house measures (``benchmarks/house_measures.py``): the checker on hand-made trees, and
what has been fixed in ``rad2cli/`` stays fixed, in every module (no exemptions)."""

from __future__ import annotations

import importlib.util
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("house_measures", REPO / "benchmarks" / "house_measures.py")
house_measures = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("house_measures", house_measures)
_spec.loader.exec_module(house_measures)

def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "pkg"
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return root


def test_the_checker_counts_each_measure(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(81))
    root = _tree(tmp_path, {
        "__init__.py": "",
        "a.py": "from pkg import b\n\ndef f():\n    return b._hidden\n",
        "b.py": "def g():\n    from pkg.a import f  # a circle behind a function-level import\n    return f\n",
        "c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import d\n",
        "d.py": "from pkg.c import TYPE_CHECKING\nfrom .b import _private\n",
        "long.py": f"def long():\n{body}\n",
        "fast_kernel.py": f"def kernel():\n{body}\n",
        "sim/__init__.py": "",
        "sim/x.py": "import pkg.tracking.runs\n" + "\n" * 501,
        "tracking/__init__.py": "",
        "tracking/runs.py": "",
        "engine/__init__.py": "",
        "engine/loop.py": "from pkg.recipes import sim  # the engine must not know a recipe\n",
        "recipes/__init__.py": "",
        "recipes/sim.py": "from pkg.tracking import runs\n",
        "recipes/demo.py": "from pkg.rl import train  # the whole chain sits above rl\n",
        "rl/__init__.py": "",
        "rl/train.py": "from pkg.recipes import sim\n",
    })
    m = house_measures.measure(root)
    assert m["cycles"] == [["pkg.a", "pkg.b"]]  # c ↔ d is only a type-checking import
    assert m["private_imports"] == ["pkg.a:4 pkg.b._hidden", "pkg.d:2 from pkg.b import _private"]
    assert m["long_functions"] == ["pkg.long:long 82"]
    assert m["long_modules"] == ["pkg.sim.x 502"]
    assert m["upward_imports"] == ["pkg.engine.loop -> pkg.recipes.sim", "pkg.sim.x -> pkg.tracking.runs"]
    assert m["counts"] == {"long_modules": 1, "long_functions": 1, "private_imports": 2, "upward_imports": 2,
                           "cycles": 1}


def test_floors_of_the_layout():
    floor = house_measures.floor
    assert [floor(f"rad2cli.{m}") for m in ("errors", "sim.env", "tracking.runs", "engine.closed_loop",
                                             "recipes.evaluate", "rl.train", "ablate.cells", "recipes.demo",
                                             "cli.main")] == [0, 1, 2, 3, 4, 5, 6, 7, 8]
    assert floor("rad2cli") == 0 and floor("rad2cli.recipes") == 4


@pytest.fixture(scope="module")
def measures():
    return house_measures.measure(REPO / "rad2cli")


def test_no_import_circle(measures):
    assert measures["cycles"] == []


def test_no_private_name_crosses_modules(measures):
    assert measures["private_imports"] == []


def test_no_upward_import(measures):
    assert measures["upward_imports"] == []


def test_no_function_over_80_lines(measures):
    assert measures["long_functions"] == []


def test_no_module_over_500_lines(measures):
    assert measures["long_modules"] == []


def _mirror(module: str) -> str:
    """``rad2cli/X/Y.py`` → ``tests/X/test_Y.py`` (the file that tests it)."""
    from pathlib import PurePosixPath

    p = PurePosixPath(module)
    return str(PurePosixPath("tests") / p.parent / f"test_{p.name}")


def test_every_module_has_a_mirror_test_file():
    """``rad2cli/X/Y.py`` is tested in ``tests/X/test_Y.py`` (issue 32)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    modules = sorted(str(p.relative_to(root / "rad2cli")) for p in (root / "rad2cli").rglob("*.py")
                     if p.name != "__init__.py")
    assert len(modules) > 100
    missing = [m for m in modules if not (root / _mirror(m)).exists()]
    assert missing == [], f"add a mirror test file for each: {missing}"


def test_mirror_path():
    assert _mirror("errors.py") == "tests/test_errors.py"
    assert _mirror("data/sources/synthetic/roads.py") == "tests/data/sources/synthetic/test_roads.py"
