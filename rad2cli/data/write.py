"""Writing a dataset version (:func:`write_dataset`).

Clips are validated and streamed in chunks of ``chunk_clips`` into the three tables of a
staging folder (:mod:`rad2cli.data.staging`): chunk ``i`` is row group ``i`` of every
table, and each table's hash runs over its row groups as written. The ``signals`` table
is opened at the first chunk that has a signal (earlier chunks get empty row groups), so
a dataset without signals has no such file. The version is the
hash over the table hashes, the subsets and the extra tables; the manifest is sealed and
the folder renamed into place, so a crash or Ctrl-C never leaves a partial version.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path
from typing import Iterable

import pyarrow as pa
import pyarrow.parquet as pq

from rad2cli import __version__
from rad2cli.data.clip import Clip
from rad2cli.data.dataset import Dataset
from rad2cli.data.integrity import FILE_HASHES, file_sha256, seal_manifest
from rad2cli.data.layout import (DEFAULT_CHUNK_CLIPS, MANIFEST, OPTIONAL_TABLES, SUBSETS, TABLES, check_subset_name,
                                 hash_group, hash_table)
from rad2cli.data.parquet_io import WRITE_OPTIONS, write_table
from rad2cli.data.schema import SCHEMA_VERSION, SCHEMAS, clips_to_tables, validate_clip
from rad2cli.data.staging import abandon, open_staging, owner_file
from rad2cli.errors import Rad2InputError
from rad2cli.events import Events, emit
from rad2cli.paths import check_inside, check_name, datasets_dir, disk_full_error, is_disk_full


class _ClipTables:
    """The clip tables of a staging folder being written, with their running hashes and
    row counts (``signals`` among them once a chunk had a signal). ``writing`` is the file
    a full disk is reported against."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.writing = tmp
        self.writers: dict[str, pq.ParquetWriter] = {}
        self.hashes: dict = {}
        self.counts: dict[str, int] = {}
        self.chunks = 0

    @property
    def tables(self) -> tuple[str, ...]:
        """The tables written, in hashing order (:func:`rad2cli.data.layout.clip_tables`)."""
        return tuple(self.writers)

    def _open(self, t: str) -> None:
        self.writing = self.tmp / f"{t}.parquet"
        self.writers[t] = pq.ParquetWriter(self.writing, SCHEMAS[t], compression="zstd", **WRITE_OPTIONS)
        self.hashes[t] = hashlib.sha256()
        self.counts[t] = 0

    def open(self) -> None:
        for t in TABLES:
            self._open(t)

    def _write(self, t: str, table: pa.Table) -> None:
        self.writing = self.tmp / f"{t}.parquet"
        # One row group per chunk in every table keeps clip -> row group trivial.
        self.writers[t].write_table(table, row_group_size=max(table.num_rows, 1))
        hash_group(self.hashes[t], t, table)
        self.counts[t] += table.num_rows

    def flush(self, chunk: list[Clip]) -> None:
        tabs = clips_to_tables(chunk)
        for t in OPTIONAL_TABLES:
            if tabs[t].num_rows and t not in self.writers:
                self._open(t)
                for _ in range(self.chunks):  # the chunks before: empty row groups
                    self._write(t, SCHEMAS[t].empty_table())
        for t in self.tables:
            self._write(t, tabs[t])
        self.chunks += 1
        chunk.clear()

    def close(self) -> None:
        for t, w in self.writers.items():
            self.writing = self.tmp / f"{t}.parquet"
            w.close()

    def top_hash(self):
        """The version hash so far: over each table's hash, in table order."""
        top = hashlib.sha256()
        for t in self.tables:
            top.update(self.hashes[t].digest())
        return top


def _write_clips(out: _ClipTables, clips: Iterable[Clip], chunk_clips: int,
                 on_event: Events | None) -> tuple[set[str], dict[str, int]]:
    """Validate and write every clip; returns the clip ids and the clips per scenario."""
    seen: set[str] = set()
    scenarios: dict[str, int] = {}
    chunk: list[Clip] = []
    for clip in clips:
        validate_clip(clip)
        if clip.clip_id in seen:
            raise Rad2InputError("duplicate clip id", clip=clip.clip_id, field="clip_id")
        seen.add(clip.clip_id)
        scenarios[clip.scenario] = scenarios.get(clip.scenario, 0) + 1
        chunk.append(clip)
        if len(chunk) >= chunk_clips:
            out.flush(chunk)
        emit(on_event, "advance", n=1)
    if chunk:
        out.flush(chunk)
    return seen, scenarios


def _checked_subsets(subsets: dict[str, list[str]] | None, seen: set[str]) -> dict[str, list[str]]:
    """Subsets sorted by name, each name checked and naming only clips written."""
    subsets = {k: list(v) for k, v in sorted((subsets or {}).items())}
    for k, v in subsets.items():
        check_subset_name(k)
        missing = [c for c in v if c not in seen]
        if missing:
            raise Rad2InputError(f"subset {k!r} names clips that are not in the dataset", clip=missing[0],
                                 field="subsets")
    return subsets


def _write_extra_tables(tmp: Path, extra_tables: dict[str, pa.Table] | None, top) -> None:
    """Write the extra tables beside the clip tables, by name, each hashed into ``top``."""
    for tname, table in sorted((extra_tables or {}).items()):
        check_name(tname, "table")
        if tname in TABLES or tname in OPTIONAL_TABLES:
            raise Rad2InputError(f"extra table {tname!r} would replace a clip table", field="extra_tables")
        write_table(table, tmp / f"{tname}.parquet")
        h = hashlib.sha256()
        hash_table(h, table)
        top.update(h.digest())


def _manifest(name: str, version: str, out: _ClipTables, scenarios: dict[str, int], *, source: str,
              params: dict | None, parents: list[str] | None, run_id: str | None, chunk_clips: int,
              subsets: dict[str, list[str]], extra: dict | None, extra_tables: dict | None) -> dict:
    """The manifest's fields, in the order they are written (before the file hashes and the seal)."""
    return {
        "name": name,
        "version": version,
        "schema_version": SCHEMA_VERSION,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "source": {"name": source, "params": params or {}},
        "parents": list(parents or []),
        "run_id": run_id,
        "row_counts": out.counts,
        "scenarios": dict(sorted(scenarios.items())),
        "chunk_clips": chunk_clips,
        "table_hashes": {t: out.hashes[t].hexdigest() for t in out.tables},
        "rad2_version": __version__,
        **({"subsets": {k: len(v) for k, v in subsets.items()}} if subsets else {}),
        **({"extra_tables": sorted(extra_tables)} if extra_tables else {}),
        **(extra or {}),
    }


def _seal_and_publish(out: _ClipTables, manifest: dict, subsets: dict[str, list[str]],
                      extra_tables: dict | None, final: Path) -> Dataset:
    """Write subsets.json, the file hashes and the sealed manifest, then rename the staging
    folder to ``final`` (an identical version already there is kept as it is)."""
    tmp = out.tmp
    if subsets:
        (tmp / SUBSETS).write_text(json.dumps(subsets, indent=1))
    files = [f"{t}.parquet" for t in (*out.tables, *sorted(extra_tables or {}))] + ([SUBSETS] if subsets else [])
    manifest[FILE_HASHES] = {f: file_sha256(tmp / f) for f in files}  # bytes as written: verify's first check
    out.writing = tmp / MANIFEST
    (tmp / MANIFEST).write_text(json.dumps(seal_manifest(manifest), indent=2))
    if final.exists():
        shutil.rmtree(tmp, ignore_errors=True)
    else:
        final.parent.mkdir(parents=True, exist_ok=True)
        os.rename(tmp, final)
    owner_file(tmp).unlink(missing_ok=True)
    return Dataset(final)


def write_dataset(
    name: str,
    clips: Iterable[Clip],
    *,
    source: str,
    params: dict | None = None,
    parents: list[str] | None = None,
    run_id: str | None = None,
    root: Path | None = None,
    chunk_clips: int = DEFAULT_CHUNK_CLIPS,
    on_event: Events | None = None,
    subsets: dict[str, list[str]] | None = None,
    extra: dict | None = None,
    extra_tables: dict[str, pa.Table] | None = None,
) -> Dataset:
    """Validate and write ``clips`` as a new version of dataset ``name``; return it opened.

    An identical version that already exists is returned as it is (nothing is
    overwritten). ``on_event`` gets "advance" {"n": 1} after each clip (rad2cli.events).
    subsets: named clip-id lists (e.g. ``"safety/eval"``), addressable as
    ``NAME@VERSION:SUBSET``; they are part of the version hash. extra: more manifest
    fields (e.g. curation parameters); extra_tables: more Parquet files beside the
    clip tables (e.g. per-clip statistics), also hashed. run_id: the run that writes it
    (the caller opens the run; the data layer only records its id).
    """
    check_name(name, "dataset")
    root = Path(root) if root is not None else datasets_dir()
    if (root / name).exists() or (root / name).is_symlink():
        check_inside(root / name, root, "dataset")
    out = _ClipTables(open_staging(root / ".staging", name))
    try:
        out.open()
        seen, scenarios = _write_clips(out, clips, chunk_clips, on_event)
        out.close()
        if not seen:
            raise Rad2InputError("no clips to write", field="clips")
        top = out.top_hash()
        subsets = _checked_subsets(subsets, seen)
        if subsets:
            top.update(json.dumps(subsets, sort_keys=True).encode())
        _write_extra_tables(out.tmp, extra_tables, top)
        version = top.hexdigest()[:12]
        manifest = _manifest(name, version, out, scenarios, source=source, params=params, parents=parents,
                             run_id=run_id, chunk_clips=chunk_clips, subsets=subsets, extra=extra,
                             extra_tables=extra_tables)
        return _seal_and_publish(out, manifest, subsets, extra_tables, root / name / version)
    except OSError as err:
        abandon(out.writers, out.tmp)
        if is_disk_full(err):
            raise disk_full_error(err, out.writing, f"dataset {name}") from None
        raise
    except BaseException:
        abandon(out.writers, out.tmp)
        raise
