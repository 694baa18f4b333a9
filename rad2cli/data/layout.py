"""What a dataset version folder holds, and the checks on it: the three clip tables (and
``signals`` where a clip has one), ``manifest.json`` with the fields readers rely on,
``subsets.json``, and the content hash a version is named by (:func:`hash_group` over
each table's row groups, as written)."""

from __future__ import annotations

import re
from pathlib import Path

import pyarrow as pa

from rad2cli.errors import Rad2InputError

TABLES = ("clips", "tracks", "map")
OPTIONAL_TABLES = ("signals",)
"""Clip tables written only where some clip has rows in them; a version without one has
no file, no ``table_hashes`` entry and the version hash it had before the table existed."""
MANIFEST = "manifest.json"
SUBSETS = "subsets.json"
DEFAULT_CHUNK_CLIPS = 8
_SUBSET_PART = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")


def check_subset_name(name: str) -> str:
    """Subset names are one or two lowercase parts: ``safety``, ``safety/eval``."""
    parts = name.split("/")
    if not 1 <= len(parts) <= 2 or not all(_SUBSET_PART.fullmatch(p) for p in parts):
        raise Rad2InputError(f"invalid subset name {name!r}: use lowercase parts like 'safety/eval'", field="subset")
    return name


def clip_tables(manifest: dict) -> tuple[str, ...]:
    """The clip tables of a version, in hashing order: :data:`TABLES`, then the optional
    tables its manifest records a hash for."""
    have = manifest.get("table_hashes") or {}
    return TABLES + tuple(t for t in OPTIONAL_TABLES if t in have)


def hash_group(h, name: str, table: pa.Table) -> None:
    """Hash one row group of clip table ``name`` into ``h``. An optional table's empty row
    groups (chunks without signals) add nothing, however the reader chunks them."""
    if name in OPTIONAL_TABLES and table.num_rows == 0:
        return
    hash_table(h, table)


def hash_table(h, table: pa.Table) -> None:
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as w:
        w.write_table(table)
    h.update(sink.getvalue().to_pybytes())


def check_manifest(m: object, path: Path) -> None:
    """Fields readers and ``rad2 datasets`` rely on, with their types."""
    if not isinstance(m, dict):
        raise Rad2InputError("manifest is not a JSON object", file=path)

    def need(key: str, ok: bool, what: str):
        if not ok:
            raise Rad2InputError(f"manifest {key!r} is missing or not {what}", file=path, field=key)

    def is_int(v) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    for k in ("name", "version"):
        need(k, isinstance(m.get(k), str) and bool(m.get(k)), "a non-empty string")
    need("schema_version", is_int(m.get("schema_version")), "an integer")
    rc = m.get("row_counts")
    need("row_counts", isinstance(rc, dict) and all(is_int(rc.get(t)) and rc[t] >= 0 for t in clip_tables(m)),
         "an object of non-negative clips/tracks/map counts")
    if "chunk_clips" in m:
        need("chunk_clips", is_int(m["chunk_clips"]) and m["chunk_clips"] >= 1, "a positive integer")
    src = m.get("source")
    need("source", isinstance(src, dict) and isinstance(src.get("name"), str)
         and isinstance(src.get("params", {}), dict), "an object with a name")
    need("created", isinstance(m.get("created"), str), "a string")
    if m.get("run_id") is not None:
        need("run_id", isinstance(m["run_id"], str), "a string")
    if m.get("parents") is not None:
        need("parents", isinstance(m["parents"], list) and all(isinstance(p, str) for p in m["parents"]),
             "a list of dataset refs")
    if m.get("scenarios") is not None:
        need("scenarios", isinstance(m["scenarios"], dict), "an object")
