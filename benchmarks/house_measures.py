"""The house issue's countable measures over ``rad2cli/``; prints one JSON object.

- ``long_modules``: modules over 500 lines;
- ``long_functions``: functions and methods over 80 lines (``def`` line to last line,
  decorators excluded), outside the numba kernels (``*_kernel.py``);
- ``private_imports``: a private name (one leading underscore, not a dunder) of another
  ``rad2cli`` module used here, as ``from x import _y`` or as ``x._y`` on a module
  imported under any name;
- ``cycles``: circles in the module import graph, counting every import statement,
  function-level ones included (only ``if TYPE_CHECKING:`` blocks are left out: they
  never run). A circle is a strongly connected component of two or more modules; an
  import of a package counts as an edge to its ``__init__`` only;
- ``upward_imports``: a module importing one on a higher floor (:data:`FLOORS`, from the
  bottom: the small shared modules at the top level; ``data/``, ``sim/``, ``models/``,
  ``backends`` (its ``Execution`` checks a models device name);
  ``tracking/``, ``viz/``; ``engine/``; ``recipes/``; ``rl/``; ``ablate/``;
  ``recipes.demo``, the whole chain; ``cli/``). Imports within a floor are free.

Each list holds the offenders; ``counts`` sums them up. Standard library only.

    .venv/bin/python benchmarks/house_measures.py [--root rad2cli] [--summary]
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path

MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
FLOORS = {"": 0, "data": 1, "sim": 1, "models": 1, "backends": 1, "tracking": 2, "viz": 2, "engine": 3, "recipes": 4,
          "rl": 5, "ablate": 6, "recipes.demo": 7, "cli": 8}
"""Floor of each part of the package (a dotted path below the root package; the longest
match wins, any other module at the top level is on floor 0): a module may import its own floor
and those below. ``recipes.demo`` runs every stage (rl and ablate included), so it sits
above them."""


def module_name(path: Path, root: Path) -> str:
    """``rad2cli/sim/raster.py`` → ``rad2cli.sim.raster``; a package's ``__init__.py`` is
    named after the package."""
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def runtime_nodes(tree: ast.AST):
    """Every node of ``tree`` except those under ``if TYPE_CHECKING:`` (never executed)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


class Module:
    """One parsed module: its name, whether it is a package, its source lines and tree."""

    def __init__(self, path: Path, root: Path):
        self.path = path
        self.name = module_name(path, root)
        self.is_package = path.name == "__init__.py"
        self.text = path.read_text()
        self.tree = ast.parse(self.text, filename=str(path))

    def resolve(self, node: ast.ImportFrom) -> str:
        """The absolute module a ``from … import`` reads from."""
        if not node.level:
            return node.module or ""
        base = self.name.split(".")
        if not self.is_package:
            base = base[:-1]
        base = base[: len(base) - (node.level - 1)]
        return ".".join(base + ([node.module] if node.module else []))


def imports_of(mod: Module, known: set[str]) -> tuple[set[str], dict[str, str], list[str]]:
    """The ``rad2cli`` modules ``mod`` imports (graph edges), the local names bound to
    modules (for ``x._y`` look-ups) and its ``from x import _y`` offences."""
    edges: set[str] = set()
    aliases: dict[str, str] = {}
    private: list[str] = []
    for node in runtime_nodes(mod.tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in known:
                    edges.add(a.name)
                    if a.asname:
                        aliases[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom):
            source = mod.resolve(node)
            for a in node.names:
                sub = f"{source}.{a.name}"
                if sub in known:  # a submodule: the edge goes to it, not to the package
                    edges.add(sub)
                    aliases[a.asname or a.name] = sub
                elif source in known:
                    edges.add(source)
                    if _is_private(a.name) and source != mod.name:
                        private.append(f"{mod.name}:{node.lineno} from {source} import {a.name}")
    edges.discard(mod.name)
    return edges, aliases, private


def _dotted(node: ast.expr) -> str | None:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    parts.append(node.id)
    return ".".join(reversed(parts))


def private_attributes(mod: Module, aliases: dict[str, str], known: set[str]) -> list[str]:
    """``x._y`` where ``x`` names another ``rad2cli`` module (by alias or dotted path)."""
    found = []
    for node in runtime_nodes(mod.tree):
        if not (isinstance(node, ast.Attribute) and _is_private(node.attr)):
            continue
        base = _dotted(node.value)
        if base is None:
            continue
        head, _, rest = base.partition(".")
        target = aliases.get(head, head) + (f".{rest}" if rest else "")
        if target in known and target != mod.name:
            found.append(f"{mod.name}:{node.lineno} {target}.{node.attr}")
    return found


def long_functions(mod: Module) -> list[str]:
    if mod.path.name.endswith("_kernel.py"):
        return []
    found = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                qual = f"{prefix}{child.name}"
                if not isinstance(child, ast.ClassDef):
                    n = child.end_lineno - child.lineno + 1
                    if n > MAX_FUNCTION_LINES:
                        found.append(f"{mod.name}:{qual} {n}")
                visit(child, qual + ".")
            else:
                visit(child, prefix)

    visit(mod.tree, "")
    return found


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of two or more modules (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        top = stack.pop()
                        on_stack.discard(top)
                        component.append(top)
                        if top == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
    return sorted(found)


def floor(name: str) -> int:
    """The floor of module ``name`` (:data:`FLOORS`): ``pkg.recipes.demo`` → 7, ``pkg.sim.env``
    → 1, ``pkg.errors`` → 0 (as every top-level module and part not named)."""
    parts = name.split(".")[1:]
    for n in range(len(parts), 0, -1):
        key = ".".join(parts[:n])
        if key in FLOORS:
            return FLOORS[key]
    return 0


def measure(root: Path) -> dict:
    modules = [Module(p, root) for p in sorted(root.rglob("*.py"))]
    known = {m.name for m in modules}
    graph: dict[str, set[str]] = {}
    result: dict[str, list] = {"long_modules": [], "long_functions": [], "private_imports": [],
                               "upward_imports": []}
    for mod in modules:
        lines = len(mod.text.splitlines())
        if lines > MAX_MODULE_LINES:
            result["long_modules"].append(f"{mod.name} {lines}")
        result["long_functions"] += long_functions(mod)
        edges, aliases, private = imports_of(mod, known)
        graph[mod.name] = edges
        result["private_imports"] += private + private_attributes(mod, aliases, known)
        result["upward_imports"] += [f"{mod.name} -> {e}" for e in sorted(edges) if floor(e) > floor(mod.name)]
    result["cycles"] = cycles(graph)
    counts = {key: len(value) for key, value in result.items()}
    return {"root": str(root), "modules": len(modules), "counts": counts, **result}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent / "rad2cli")
    parser.add_argument("--summary", action="store_true", help="print the counts only")
    args = parser.parse_args(argv)
    report = measure(args.root.resolve())
    print(json.dumps(report["counts"] if args.summary else report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
