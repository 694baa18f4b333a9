"""Garbage collection of runs (and the datasets they wrote), protecting lineage.

Selected for deletion: runs whose status is one of ``statuses`` (default failed,
killed, interrupted — never running) and, with ``older_than_s``, that ended (or, with
no end, started) at least that long ago; and the dataset versions those runs wrote
(manifest ``run_id``). A selected run or dataset is kept anyway when a kept run or
dataset names it as a parent (``parents`` of run.json or manifest.json, or the
manifest's writing run), transitively: if a kept eval names a failed pretrain run, that
run and everything it descends from stay. :func:`plan_gc` only looks; :func:`apply_gc`
deletes (each folder renamed to a hidden name first, then removed, so nothing is
left half-deleted under its real name).
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import time
from calendar import timegm
from dataclasses import dataclass, field
from pathlib import Path

from rad2cli.errors import Rad2InputError
from rad2cli.tracking.lineage import Graph, build_graph

DEFAULT_STATUSES = ("failed", "killed", "interrupted")
_UNITS = {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 7 * 86400}


def parse_age(text: str) -> float:
    """``"7d"`` → seconds; units s, m, h, d, w."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([smhdw])\s*", text or "")
    if not m:
        raise Rad2InputError(f"invalid age {text!r}: a number and a unit s, m, h, d or w (e.g. 7d)",
                             field="older-than")
    return float(m.group(1)) * _UNITS[m.group(2)]


def folder_bytes(path: Path) -> int:
    """Bytes of the files under ``path`` (links not followed)."""
    total = 0
    for d, _, files in os.walk(path):
        for f in files:
            try:
                total += os.lstat(os.path.join(d, f)).st_size
            except OSError:
                pass
    return total


def _epoch(iso: str | None) -> float | None:
    if not iso:
        return None
    try:
        return float(timegm(time.strptime(iso, "%Y-%m-%dT%H:%M:%SZ")))
    except ValueError:
        return None


@dataclass(frozen=True)
class GcItem:
    kind: str     # "run" or "dataset"
    ref: str      # run id or name@version
    path: Path
    bytes: int
    why: str      # why it is selected, or why it is kept


@dataclass
class GcPlan:
    delete: list[GcItem] = field(default_factory=list)
    protected: list[GcItem] = field(default_factory=list)

    @property
    def bytes(self) -> int:
        return sum(i.bytes for i in self.delete)


def plan_gc(statuses=DEFAULT_STATUSES, older_than_s: float | None = None, *, runs_root: Path | None = None,
            datasets_root: Path | None = None, now: float | None = None, graph: Graph | None = None) -> GcPlan:
    """What :func:`apply_gc` would delete, and what is kept because something names it."""
    statuses = tuple(statuses)
    if "running" in statuses:
        raise Rad2InputError("gc never deletes running runs", field="status")
    unknown = [s for s in statuses if s not in ("finished", *DEFAULT_STATUSES)]
    if unknown:
        raise Rad2InputError(f"unknown status {unknown[0]!r}; expected finished, failed, killed or interrupted",
                             field="status")
    now = time.time() if now is None else now
    g = graph if graph is not None else build_graph(runs_root, datasets_root)
    selected: dict[str, str] = {}
    for k, n in g.nodes.items():
        if n.kind != "run" or n.missing or n.info.get("status") not in statuses:
            continue
        when = _epoch(n.info.get("end")) or _epoch(n.info.get("start"))
        if older_than_s is not None and (when is None or now - when < older_than_s):
            continue
        selected[k] = f"{n.info.get('status')} run"
    for k in list(selected):
        for c in g.children.get(k, []):
            if g.nodes[c].kind == "dataset" and not g.nodes[c].missing and g.nodes[c].info.get("run_id") == g.nodes[k].ref:
                selected.setdefault(c, f"written by {g.nodes[k].ref}")
    kept = {k for k, n in g.nodes.items() if k not in selected and not n.missing}
    protected: dict[str, str] = {}
    changed = True
    while changed:  # fixpoint: a protected node protects its own parents
        changed = False
        for k in selected:
            if k in protected:
                continue
            by = next((c for c in g.children.get(k, []) if c in kept), None)
            if by is not None:
                protected[k] = f"named by {g.nodes[by].kind} {g.nodes[by].ref}"
                kept.add(k)
                changed = True
    plan = GcPlan()
    for k, why in selected.items():
        n = g.nodes[k]
        item = GcItem(n.kind, n.ref, n.path, folder_bytes(n.path), protected.get(k, why))
        (plan.protected if k in protected else plan.delete).append(item)
    plan.delete.sort(key=lambda i: (i.kind, i.ref))
    plan.protected.sort(key=lambda i: (i.kind, i.ref))
    return plan


def apply_gc(plan: GcPlan) -> int:
    """Delete the plan's folders; returns the bytes freed."""
    freed = 0
    for item in plan.delete:
        if not item.path.exists():
            continue
        trash = item.path.parent / f".gc-{item.path.name}-{secrets.token_hex(3)}"
        os.rename(item.path, trash)
        shutil.rmtree(trash, ignore_errors=True)
        freed += item.bytes
        if item.kind == "dataset":
            try:
                item.path.parent.rmdir()  # the dataset's name folder, when no version is left
            except OSError:
                pass
    return freed
