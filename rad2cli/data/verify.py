"""``rad2 datasets verify``: recompute each dataset version's checksums, file by file.

For every version folder the check goes, cheapest first:

1. ``manifest.json`` parses, has the fields readers rely on, and matches its own
   ``manifest_sha256`` (versions written before it existed: parsed only).
2. Each file the version hash covers (clips, tracks, map, signals where recorded, extra
   tables, subsets.json):
   its bytes against ``file_sha256``. Equal bytes mean equal content, so the table
   hashes recorded in the manifest stand for it without decoding.
3. A file whose bytes differ, that has no recorded byte hash (older versions), or
   every clip table with ``deep`` (``--deep``), is decoded with Parquet page checksums on and its content hash recomputed the way
   :func:`rad2cli.data.store.write_dataset` computed it (row group by row group, cast to
   the schema), then compared with ``table_hashes``.
4. The version (the first 12 hex digits of the hash over the table hashes, the subsets
   and the extra tables) is recomputed from the results of 2–3.

Each file ends ``intact``, ``modified`` (bytes or content differ from what was
recorded) or ``unreadable`` (missing, or refused by a page checksum or the decoder).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

from rad2cli.data.integrity import FILE_HASHES, file_sha256, manifest_intact
from rad2cli.data.parquet_io import READ_ERRORS, open_parquet, parquet_error, read_table
from rad2cli.data.schema import SCHEMAS
from rad2cli.data.layout import clip_tables, hash_group
from rad2cli.data.store import MANIFEST, SUBSETS, check_manifest, hash_table, list_versions, parse_ref
from rad2cli.errors import Rad2InputError
from rad2cli.paths import check_name, datasets_dir, is_inside

STATUSES = ("intact", "modified", "unreadable")


@dataclass(frozen=True)
class FileCheck:
    """The verdict on one file of one dataset version."""

    dataset: str  # NAME@VERSION as the folder names it
    file: str  # file name inside the version folder
    status: str  # one of STATUSES
    detail: str  # what was compared, or what failed
    seconds: float  # time spent on this file


def select_versions(ref: str | None = None, root: Path | None = None) -> list[Path]:
    """Version folders: every version of every dataset (``ref`` None), every version of
    ``NAME``, or the one ``NAME@VERSION`` (a unique version prefix)."""
    root = Path(root) if root is not None else datasets_dir()
    if ref is None:
        if not root.is_dir():
            return []
        names = [d.name for d in sorted(root.iterdir())
                 if not d.name.startswith(".") and d.is_dir() and is_inside(d, root)]
        return [v for n in names for v in list_versions(n, root)]
    r = parse_ref(ref)
    if r.subset:
        raise Rad2InputError("verify checks whole versions: drop the :SUBSET part", field="dataset")
    versions = list_versions(r.name, root)
    if not versions:
        raise Rad2InputError(f"unknown dataset {r.name!r}", field="dataset")
    if r.version is None:
        return versions
    hits = [v for v in versions if v.name.startswith(r.version)]
    if len(hits) != 1:
        raise Rad2InputError(f"dataset {r.name!r} has {'no' if not hits else 'several'} version(s) matching "
                             f"{r.version!r}", field="version")
    return hits


def _read_manifest(path: Path) -> dict:
    """The parsed, field-checked manifest (Rad2InputError when it is unusable)."""
    mpath = path / MANIFEST
    try:
        m = json.loads(mpath.read_text())
    except (OSError, ValueError, RecursionError) as e:  # ValueError: JSON and UTF-8 errors
        raise Rad2InputError(f"manifest does not parse: {e}".splitlines()[0][:300], file=mpath) from None
    check_manifest(m, mpath)
    return m


def _table_digest(p: Path, table: str) -> bytes:
    """Content hash of a clip table as write_dataset computed it (page checksums verified)."""
    f = open_parquet(p)
    h = hashlib.sha256()
    for i in range(f.metadata.num_row_groups):
        try:
            group = f.read_row_group(i)
        except READ_ERRORS as e:
            raise parquet_error(e, p) from None
        try:
            group = group.cast(SCHEMAS[table])
        except READ_ERRORS as e:
            raise Rad2InputError(f"{table} table does not fit the schema: {e}".splitlines()[0][:300], file=p) from None
        hash_group(h, table, group)
    return h.digest()


def _check_file(path: Path, name: str, m: dict, deep: bool = False) -> tuple[str, str, bytes | None]:
    """(status, detail, content digest for the version hash; None when unknown). ``deep``:
    decode and rehash a clip table even when its bytes match."""
    p = path / name
    if not p.is_file():
        return "unreadable", "missing", None
    stem = name.removesuffix(".parquet")
    tables = clip_tables(m)
    recorded = (m.get(FILE_HASHES) or {}).get(name)
    want = (m.get("table_hashes") or {}).get(stem) if stem in tables else None
    bytes_ok = recorded is not None and file_sha256(p) == recorded
    if bytes_ok and stem in tables and want and not deep:
        return "intact", "bytes match file_sha256", bytes.fromhex(want)
    try:
        if name == SUBSETS:
            digest = json.dumps(json.loads(p.read_text()), sort_keys=True).encode()
        elif stem in tables:
            digest = _table_digest(p, stem)
        else:
            h = hashlib.sha256()
            hash_table(h, read_table(p))
            digest = h.digest()
    except Rad2InputError as e:
        return "unreadable", e.message, None
    except (OSError, ValueError, RecursionError) as e:
        return "unreadable", f"{type(e).__name__}: {e}".splitlines()[0][:300], None
    if want and digest.hex() != want:
        return "modified", "content differs from table_hashes", digest
    if recorded is not None and not bytes_ok:
        # only clip tables have a content hash of their own to tell a metadata change from a value change
        why = " (decoded values match: metadata or padding changed)" if want else ""
        return "modified", "bytes differ from file_sha256" + why, digest
    if deep and want:
        return "intact", "content hash recomputed" + (", bytes match file_sha256" if bytes_ok else ""), digest
    return "intact", "bytes match file_sha256" if bytes_ok else "decoded; no byte hash recorded", digest


def _version_digest(m: dict, digests: dict[str, bytes]) -> str:
    top = hashlib.sha256()
    for t in clip_tables(m):
        top.update(digests[f"{t}.parquet"])
    if SUBSETS in digests:
        top.update(digests[SUBSETS])
    for tname in sorted(m.get("extra_tables") or []):
        top.update(digests[f"{tname}.parquet"])
    return top.hexdigest()[:12]


def verify_version(path: Path, deep: bool = False) -> list[FileCheck]:
    """Check one version folder; one :class:`FileCheck` per file (manifest last).
    ``deep``: recompute every table's content hash, also where the bytes match."""
    path = Path(path)
    label = f"{path.parent.name}@{path.name}"
    t0 = time.perf_counter()
    try:
        m = _read_manifest(path)
    except Rad2InputError as e:
        return [FileCheck(label, MANIFEST, "unreadable", e.message, time.perf_counter() - t0)]
    t_manifest = time.perf_counter() - t0
    extra = [f"{check_name(t, 'table')}.parquet" for t in sorted(m.get("extra_tables") or [])]
    files = [f"{t}.parquet" for t in clip_tables(m)] + extra + ([SUBSETS] if (path / SUBSETS).is_file() else [])
    out, digests = [], {}
    for name in files:
        t1 = time.perf_counter()
        status, detail, digest = _check_file(path, name, m, deep)
        out.append(FileCheck(label, name, status, detail, time.perf_counter() - t1))
        if digest is not None:
            digests[name] = digest
    t1 = time.perf_counter()
    sealed = manifest_intact(m)
    if sealed is False:
        status, detail = "modified", "does not match manifest_sha256"
    elif path.name != m["version"] or m["name"] != path.parent.name:
        status, detail = "modified", f"names {m['name']}@{m['version']}, the folder is {label}"
    elif len(digests) < len(files):
        status, detail = "intact", "parsed; version not recomputed (a file is unreadable)"
    elif _version_digest(m, digests) != m["version"]:
        status = "modified"
        detail = "content does not match the version hash" + ("" if any(c.status != "intact" for c in out) else
                                                            " (no file-level hash pins the file at fault)")
    else:
        status, detail = "intact", "version hash recomputed" + ("" if sealed else "; no manifest_sha256 recorded")
    out.append(FileCheck(label, MANIFEST, status, detail, t_manifest + time.perf_counter() - t1))
    return out


def verify_datasets(ref: str | None = None, root: Path | None = None, deep: bool = False) -> list[FileCheck]:
    """:func:`verify_version` over :func:`select_versions`."""
    return [c for v in select_versions(ref, root) for c in verify_version(v, deep)]
