"""Versioned clip datasets on disk: ``datasets/<name>/<version>/``.

A version is the content hash of the three tables. Writes stream clips in chunks into
``datasets/.staging/`` and rename the finished folder into place, so a crash or Ctrl-C
never leaves a partial version. Each table's row group ``i`` holds the same chunk of
clips in all three tables, which makes a single-clip read one row group per table.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rad2cli import __version__
from rad2cli.data.clip import Clip
from rad2cli.data.schema import SCHEMA_VERSION, SCHEMAS, check_table_schema, clips_to_tables, tables_to_clips, validate_clip
from rad2cli.errors import Rad2InputError
from rad2cli.paths import check_name, datasets_dir

TABLES = ("clips", "tracks", "map")
MANIFEST = "manifest.json"
DEFAULT_CHUNK_CLIPS = 8


def _hash_table(h, table: pa.Table) -> None:
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as w:
        w.write_table(table)
    h.update(sink.getvalue().to_pybytes())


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
    on_clip=None,
) -> "Dataset":
    """Validate and write ``clips`` as a new version of dataset ``name``; return it opened.

    An identical version that already exists is returned as it is (nothing is
    overwritten). ``on_clip`` is called after each clip (progress bars).
    """
    check_name(name, "dataset")
    root = Path(root) if root is not None else datasets_dir()
    staging_root = root / ".staging"
    staging_root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"{name}-", dir=staging_root))
    try:
        writers = {t: pq.ParquetWriter(tmp / f"{t}.parquet", SCHEMAS[t], compression="zstd") for t in TABLES}
        hashes = {t: hashlib.sha256() for t in TABLES}
        counts = {t: 0 for t in TABLES}
        seen: set[str] = set()
        scenarios: dict[str, int] = {}
        chunk: list[Clip] = []

        def flush():
            tabs = clips_to_tables(chunk)
            for t in TABLES:
                # One row group per chunk in every table keeps clip -> row group trivial.
                writers[t].write_table(tabs[t], row_group_size=max(tabs[t].num_rows, 1))
                _hash_table(hashes[t], tabs[t])
                counts[t] += tabs[t].num_rows
            chunk.clear()

        for clip in clips:
            validate_clip(clip)
            if clip.clip_id in seen:
                raise Rad2InputError("duplicate clip id", clip=clip.clip_id, field="clip_id")
            seen.add(clip.clip_id)
            scenarios[clip.scenario] = scenarios.get(clip.scenario, 0) + 1
            chunk.append(clip)
            if len(chunk) >= chunk_clips:
                flush()
            if on_clip is not None:
                on_clip(clip)
        if chunk:
            flush()
        for w in writers.values():
            w.close()
        if not seen:
            raise Rad2InputError("no clips to write", field="clips")
        top = hashlib.sha256()
        for t in TABLES:
            top.update(hashes[t].digest())
        version = top.hexdigest()[:12]
        manifest = {
            "name": name,
            "version": version,
            "schema_version": SCHEMA_VERSION,
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "source": {"name": source, "params": params or {}},
            "parents": list(parents or []),
            "run_id": run_id,
            "row_counts": counts,
            "scenarios": dict(sorted(scenarios.items())),
            "chunk_clips": chunk_clips,
            "table_hashes": {t: hashes[t].hexdigest() for t in TABLES},
            "rad2_version": __version__,
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))
        final = root / name / version
        if final.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            final.parent.mkdir(parents=True, exist_ok=True)
            os.rename(tmp, final)
        return Dataset(final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@dataclass
class DatasetRef:
    name: str
    version: str | None


def parse_ref(ref: str) -> DatasetRef:
    name, _, version = ref.partition("@")
    check_name(name, "dataset")
    if version:
        check_name(version, "dataset version")
    return DatasetRef(name, version or None)


def list_versions(name: str, root: Path | None = None) -> list[Path]:
    """Versions of a dataset, oldest first (by manifest creation time)."""
    root = Path(root) if root is not None else datasets_dir()
    d = root / name
    if not d.is_dir():
        return []
    vs = [p for p in d.iterdir() if (p / MANIFEST).is_file()]
    return sorted(vs, key=lambda p: ((p / MANIFEST).stat().st_mtime, p.name))


def list_datasets(root: Path | None = None) -> list["Dataset"]:
    root = Path(root) if root is not None else datasets_dir()
    if not root.is_dir():
        return []
    out = []
    for d in sorted(root.iterdir()):
        if d.name.startswith(".") or not d.is_dir():
            continue
        out.extend(Dataset(v) for v in list_versions(d.name, root))
    return out


def open_dataset(ref: str, root: Path | None = None) -> "Dataset":
    """Open ``NAME`` (newest version) or ``NAME@VERSION`` (a version or a unique prefix)."""
    r = parse_ref(ref)
    versions = list_versions(r.name, root)
    if not versions:
        raise Rad2InputError(f"unknown dataset {r.name!r}", field="dataset")
    if r.version is None:
        return Dataset(versions[-1])
    hits = [v for v in versions if v.name.startswith(r.version)]
    if len(hits) != 1:
        raise Rad2InputError(
            f"dataset {r.name!r} has {'no' if not hits else 'several'} version(s) matching {r.version!r}",
            field="version",
        )
    return Dataset(hits[0])


class Dataset:
    """A dataset version opened for reading. Iterate clips or fetch one by id."""

    def __init__(self, path: Path):
        self.path = Path(path)
        mpath = self.path / MANIFEST
        try:
            self.manifest = json.loads(mpath.read_text())
        except FileNotFoundError:
            raise Rad2InputError("dataset has no manifest", file=mpath) from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise Rad2InputError(f"corrupt manifest: {e}", file=mpath) from None
        for k in ("name", "version", "schema_version", "row_counts"):
            if k not in self.manifest:
                raise Rad2InputError(f"manifest lacks {k!r}", file=mpath, field=k)
        if self.manifest["schema_version"] != SCHEMA_VERSION:
            raise Rad2InputError(
                f"schema version {self.manifest['schema_version']} is not supported (expected {SCHEMA_VERSION})",
                file=mpath, field="schema_version",
            )
        self._files: dict[str, pq.ParquetFile] = {}
        self._clips_df: pd.DataFrame | None = None
        self._pos: dict[str, int] | None = None

    @property
    def name(self) -> str:
        return self.manifest["name"]

    @property
    def version(self) -> str:
        return self.manifest["version"]

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.version}"

    def _file(self, table: str) -> pq.ParquetFile:
        f = self._files.get(table)
        if f is None:
            p = self.path / f"{table}.parquet"
            try:
                f = pq.ParquetFile(p)
            except FileNotFoundError:
                raise Rad2InputError(f"missing {table} table", file=p) from None
            except (pa.ArrowInvalid, OSError) as e:
                raise Rad2InputError(f"corrupt Parquet: {e}".splitlines()[0], file=p) from None
            check_table_schema(f.schema_arrow.empty_table(), table, p)
            self._files[table] = f
        return f

    def _read_group(self, table: str, i: int) -> pa.Table:
        p = self.path / f"{table}.parquet"
        try:
            return self._file(table).read_row_group(i)
        except (pa.ArrowInvalid, OSError) as e:
            raise Rad2InputError(f"corrupt Parquet: {e}".splitlines()[0], file=p) from None

    @property
    def clips_table(self) -> pd.DataFrame:
        """The clips table (one row per clip) as pandas."""
        if self._clips_df is None:
            p = self.path / "clips.parquet"
            f = self._file("clips")
            try:
                self._clips_df = f.read().to_pandas()
            except (pa.ArrowInvalid, OSError) as e:
                raise Rad2InputError(f"corrupt Parquet: {e}".splitlines()[0], file=p) from None
            self._pos = {cid: i for i, cid in enumerate(self._clips_df["clip_id"])}
        return self._clips_df

    @property
    def _index(self) -> dict[str, int]:
        """Clip id -> row in the clips table."""
        self.clips_table  # noqa: B018  (loads the table and the index)
        return self._pos

    @property
    def clip_ids(self) -> list[str]:
        return list(self.clips_table["clip_id"])

    def __len__(self) -> int:
        return len(self.clips_table)

    def _chunk(self) -> int:
        return int(self.manifest.get("chunk_clips", DEFAULT_CHUNK_CLIPS))

    def _group_clips(self, g: int, ids: list[str] | None = None) -> list[Clip]:
        df = self.clips_table
        k = self._chunk()
        rows = df.iloc[g * k:(g + 1) * k]
        tracks, mp = self._read_group("tracks", g), self._read_group("map", g)
        if ids is not None:
            rows = rows[rows["clip_id"].isin(ids)]
            sel = pa.array(ids, type=pa.string())
            tracks = tracks.filter(pc.is_in(tracks["clip_id"], value_set=sel))
            mp = mp.filter(pc.is_in(mp["clip_id"], value_set=sel))
        return tables_to_clips(rows, tracks, mp, file=self.path / "tracks.parquet")

    def clip(self, clip_id: str) -> Clip:
        """One clip by id (reads one row group of each table)."""
        pos = self._index.get(clip_id)
        if pos is None:
            raise Rad2InputError(f"dataset {self.ref} has no clip {clip_id!r}", clip=clip_id, field="clip_id")
        return self._group_clips(pos // self._chunk(), [clip_id])[0]

    def __iter__(self) -> Iterator[Clip]:
        n = len(self)
        k = self._chunk()
        for g in range((n + k - 1) // k):
            yield from self._group_clips(g)

    def clips(self, ids: list[str] | None = None) -> list[Clip]:
        """Clips by id (in the given order), or all clips."""
        if ids is None:
            return list(self)
        by_group: dict[int, list[str]] = {}
        for cid in ids:
            pos = self._index.get(cid)
            if pos is None:
                raise Rad2InputError(f"dataset {self.ref} has no clip {cid!r}", clip=cid, field="clip_id")
            by_group.setdefault(pos // self._chunk(), []).append(cid)
        got = {}
        for g, gids in by_group.items():
            for c in self._group_clips(g, gids):
                got[c.clip_id] = c
        return [got[c] for c in ids]
