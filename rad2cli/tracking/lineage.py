"""Lineage: the graph of datasets and runs, from source datasets to evaluations.

Nodes are runs (``run:<id>``) and dataset versions (``dataset:<name>@<version>``).
An edge parent → child comes from:

- a run's ``run.json``: ``parents.datasets`` and ``parents.runs`` → the run, and the
  run → each of its ``outputs.datasets``;
- a dataset's ``manifest.json``: each of its ``parents`` and its writing ``run_id`` →
  the dataset.

A reference to something that no longer exists (deleted, or a version prefix that
matches nothing) becomes a node marked ``missing``. Manifests are read as JSON here
(no dataset validation), so lineage works on datasets of any schema version.
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

from rad2cli.errors import Rad2InputError
from rad2cli.paths import datasets_dir
from rad2cli.tracking.runs import find_run, list_runs

MANIFEST = "manifest.json"


@dataclass
class Node:
    key: str                 # "run:<id>" or "dataset:<name>@<version>"
    kind: str                # "run" or "dataset"
    ref: str                 # run id or name@version
    info: dict = field(default_factory=dict)  # run.json / manifest.json (empty when missing)
    path: Path | None = None
    missing: bool = False

    @property
    def label(self) -> str:
        if self.missing:
            return f"{self.kind} {self.ref} (missing)"
        if self.kind == "run":
            return f"{self.info.get('command', '?')}  {self.ref}  [{self.info.get('status', '?')}]"
        src = (self.info.get("source") or {}).get("name", "?")
        clips = (self.info.get("row_counts") or {}).get("clips")
        return f"dataset {self.ref}  ({src}{'' if clips is None else f', {clips} clips'})"


@dataclass
class Graph:
    nodes: dict[str, Node] = field(default_factory=dict)
    parents: dict[str, list[str]] = field(default_factory=dict)
    children: dict[str, list[str]] = field(default_factory=dict)

    def add_edge(self, parent: str, child: str) -> None:
        if parent == child:
            return
        ps = self.parents.setdefault(child, [])
        if parent not in ps:
            ps.append(parent)
            self.children.setdefault(parent, []).append(child)

    def ancestors(self, key: str) -> list[str]:
        return _walk(key, self.parents)

    def descendants(self, key: str) -> list[str]:
        return _walk(key, self.children)


def _walk(start: str, nxt: dict[str, list[str]]) -> list[str]:
    seen, out, todo = {start}, [], deque([start])
    while todo:
        for k in nxt.get(todo.popleft(), []):
            if k not in seen:
                seen.add(k)
                out.append(k)
                todo.append(k)
    return out


def read_manifests(root: Path | None = None) -> list[tuple[Path, dict]]:
    """(version folder, manifest) of every dataset version; unreadable ones skipped."""
    root = Path(root) if root is not None else datasets_dir()
    out = []
    if not root.is_dir():
        return out
    for d in sorted(root.iterdir()):
        if d.name.startswith(".") or not d.is_dir() or d.is_symlink():
            continue
        for v in sorted(d.iterdir()):
            if v.is_symlink():  # never follow (or later gc) a link out of the datasets folder
                continue
            try:
                m = json.loads((v / MANIFEST).read_text())
            except (OSError, json.JSONDecodeError, UnicodeDecodeError):
                continue
            if isinstance(m, dict):
                out.append((v, m))
    return out


def build_graph(runs_root: Path | None = None, datasets_root: Path | None = None) -> Graph:
    """All runs and dataset versions with their parent → child edges."""
    g = Graph()
    runs = list_runs(runs_root)
    for info in runs:
        g.nodes[f"run:{info['id']}"] = Node(f"run:{info['id']}", "run", info["id"], info, Path(info["path"]))
    by_name: dict[str, list[str]] = {}
    manifests = read_manifests(datasets_root)
    for path, m in manifests:
        ref = f"{m.get('name', path.parent.name)}@{m.get('version', path.name)}"
        g.nodes[f"dataset:{ref}"] = Node(f"dataset:{ref}", "dataset", ref, m, path)
        by_name.setdefault(ref.split("@")[0], []).append(ref)

    def dataset_key(ref: str) -> str:
        name, _, version = str(ref).partition("@")
        hits = [r for r in by_name.get(name, []) if r.split("@", 1)[1].startswith(version)] if version else \
            by_name.get(name, [])[-1:]
        key = f"dataset:{hits[0]}" if len(hits) == 1 else f"dataset:{ref}"
        if key not in g.nodes:
            g.nodes[key] = Node(key, "dataset", str(ref), missing=True)
        return key

    def run_key(rid: str) -> str:
        key = f"run:{rid}"
        if key not in g.nodes:
            g.nodes[key] = Node(key, "run", str(rid), missing=True)
        return key

    for info in runs:
        me = f"run:{info['id']}"
        parents = info.get("parents") or {}
        for d in parents.get("datasets") or []:
            g.add_edge(dataset_key(d), me)
        for r in parents.get("runs") or []:
            g.add_edge(run_key(r), me)
        for d in (info.get("outputs") or {}).get("datasets") or []:
            g.add_edge(me, dataset_key(d))
    for path, m in manifests:
        me = f"dataset:{m.get('name', path.parent.name)}@{m.get('version', path.name)}"
        for d in m.get("parents") or []:
            g.add_edge(dataset_key(d), me)
        if m.get("run_id"):
            g.add_edge(run_key(m["run_id"]), me)
    return g


def resolve(target: str, g: Graph, runs_root: Path | None = None) -> str:
    """The node key of ``RUN`` (id or unique prefix) or ``DATASET`` (``name`` = newest
    version, ``name@version`` or a version prefix)."""
    if f"run:{target}" in g.nodes and not g.nodes[f"run:{target}"].missing:
        return f"run:{target}"
    name, _, version = target.partition("@")
    refs = [n.ref for n in g.nodes.values() if n.kind == "dataset" and not n.missing and n.ref.split("@")[0] == name]
    if refs:
        if not version:
            newest = max((g.nodes[f"dataset:{r}"] for r in refs), key=lambda n: (str(n.info.get("created")), n.ref))
            return newest.key
        hits = [r for r in refs if r.split("@", 1)[1].startswith(version)]
        if len(hits) == 1:
            return f"dataset:{hits[0]}"
        raise Rad2InputError(f"dataset {name!r} has {'no' if not hits else 'several'} version(s) matching "
                             f"{version!r}", field="dataset")
    try:
        return f"run:{find_run(target, runs_root)['id']}"
    except Rad2InputError as e:
        if "unknown run" in str(e):
            raise Rad2InputError(f"unknown run or dataset {target!r}", field="target") from None
        raise


# ---------------------------------------------------------------- rendering


def rich_tree(g: Graph, key: str):
    """The node, its ancestors (parents as branches) and descendants, as a Rich Tree.

    A node reached twice (a DAG) is expanded once and then shown as ``(see above)``.
    """
    from rich.text import Text
    from rich.tree import Tree

    def style(n: Node) -> str:
        return "red" if n.missing else ("cyan" if n.kind == "dataset" else "")

    root = Tree(Text(g.nodes[key].label, style="bold"))
    for title, nxt in (("ancestors", g.parents), ("descendants", g.children)):
        branch = root.add(Text(title, style="dim"))
        shown: set[str] = set()

        def grow(t, k):
            for c in nxt.get(k, []):
                n = g.nodes[c]
                if c in shown:
                    t.add(Text(n.label + "  (see above)", style="dim"))
                    continue
                shown.add(c)
                grow(t.add(Text(n.label, style=style(n))), c)

        grow(branch, key)
        if not nxt.get(key):
            branch.add(Text("none", style="dim"))
    return root


def _dot_id(key: str) -> str:
    return json.dumps(key)  # a quoted DOT id; json escaping is valid DOT escaping for " and \


def to_dot(g: Graph, key: str) -> str:
    """Graphviz DOT of the node, its ancestors and descendants and the edges among them."""
    keep = [key, *g.ancestors(key), *g.descendants(key)]
    inside = set(keep)
    lines = ["digraph lineage {", "  rankdir=LR;", '  node [fontname="Helvetica", fontsize=10];']
    for k in keep:
        n = g.nodes[k]
        shape = "box" if n.kind == "run" else "cylinder"
        attrs = [f"label={json.dumps(n.label)}", f"shape={shape}"]
        if n.missing:
            attrs.append("style=dashed")
        if k == key:
            attrs.append("penwidth=2")
        lines.append(f"  {_dot_id(k)} [{', '.join(attrs)}];")
    for k in keep:
        for c in g.children.get(k, []):
            if c in inside:
                lines.append(f"  {_dot_id(k)} -> {_dot_id(c)};")
    lines.append("}")
    return "\n".join(lines) + "\n"


def lineage_keys(g: Graph, key: str) -> dict[str, Iterable[str]]:
    """``{"ancestors": [...], "descendants": [...]}`` node keys (nearest first)."""
    return {"ancestors": g.ancestors(key), "descendants": g.descendants(key)}
