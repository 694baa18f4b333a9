"""A dataset version opened for reading (:class:`Dataset`): its manifest checked, clips
iterated or fetched by id one row group per table, a stored subset selected, and the
content hashes recomputed (:meth:`Dataset.verify`)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Iterator

import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rad2cli.data.clip import Clip
from rad2cli.data.integrity import manifest_intact
from rad2cli.data.layout import (DEFAULT_CHUNK_CLIPS, MANIFEST, SUBSETS, check_manifest, check_subset_name,
                                 clip_tables, hash_group, hash_table)
from rad2cli.data.parquet_io import READ_ERRORS, open_parquet, parquet_error, read_table
from rad2cli.data.schema import SCHEMA_VERSION, SCHEMAS, check_table_schema, tables_to_clips
from rad2cli.errors import Rad2InputError
from rad2cli.paths import check_name


class Dataset:
    """A dataset version opened for reading. Iterate clips or fetch one by id."""

    def __init__(self, path: Path, subset: str | None = None):
        self.path = Path(path)
        self.subset = subset
        mpath = self.path / MANIFEST
        try:
            self.manifest = json.loads(mpath.read_text())
        except FileNotFoundError:
            raise Rad2InputError("dataset has no manifest", file=mpath) from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise Rad2InputError(f"corrupt manifest: {e}", file=mpath) from None
        except RecursionError:
            raise Rad2InputError("corrupt manifest: nested too deeply", file=mpath) from None
        except OSError as e:
            raise Rad2InputError(f"cannot read manifest: {e.strerror or e}", file=mpath) from None
        check_manifest(self.manifest, mpath)
        if manifest_intact(self.manifest) is False:  # after the field checks, which name the field at fault
            raise Rad2InputError("manifest does not match its checksum (the file changed after it was written)",
                                 file=mpath, field="manifest_sha256")
        if self.manifest["schema_version"] != SCHEMA_VERSION:
            raise Rad2InputError(
                f"schema version {self.manifest['schema_version']} is not supported (expected {SCHEMA_VERSION})",
                file=mpath, field="schema_version",
            )
        self.tables = clip_tables(self.manifest)
        """The clip tables of this version (``signals`` among them where a clip has one)."""
        self._files: dict[str, pq.ParquetFile] = {}
        self._clips_df: pd.DataFrame | None = None
        self._pos: dict[str, int] | None = None
        self._subset_ids: list[str] | None = None
        if subset is not None:
            self._subset_ids = self.subset_ids(subset)

    @property
    def subsets(self) -> dict[str, list[str]]:
        """Stored subsets (name → clip ids); empty for a dataset without them."""
        p = self.path / SUBSETS
        if not p.is_file():
            return {}
        try:
            data = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise Rad2InputError(f"corrupt subsets file: {e}", file=p) from None
        if not isinstance(data, dict) or not all(isinstance(v, list) for v in data.values()):
            raise Rad2InputError("subsets file is not an object of clip-id lists", file=p, field="subsets")
        return data

    def subset_ids(self, subset: str) -> list[str]:
        """Clip ids of a subset name, a first part (all ``first/*``) or a second part (all ``*/second``)."""
        check_subset_name(subset)
        subs = self.subsets
        if subset in subs:
            return list(subs[subset])
        parts = [k for k in subs if k.split("/")[0] == subset or k.split("/")[-1] == subset]
        if not parts:
            have = ", ".join(sorted(subs)) or "none"
            raise Rad2InputError(f"dataset {self.name}@{self.version} has no subset {subset!r} (subsets: {have})",
                                 field="subset")
        seen, out = set(), []
        for k in sorted(parts):
            for c in subs[k]:
                if c not in seen:
                    seen.add(c)
                    out.append(c)
        return out

    def clip_statistics(self, clip_id: str) -> dict:
        """A curated dataset's per-clip statistics row (``curation.parquet``) as a dict; {} otherwise."""
        p = self.path / "curation.parquet"
        if not p.is_file():
            return {}
        t = read_table(p).to_pandas()
        rows = t[t["clip_id"] == clip_id] if "clip_id" in t else t.iloc[:0]
        return {k: (v.item() if hasattr(v, "item") else v) for k, v in rows.iloc[0].items()} if len(rows) else {}

    def objectives(self) -> dict[str, str]:
        """Clip id → objective (a subset's first part, e.g. "safety"), for curated datasets."""
        out = {}
        for k, ids in self.subsets.items():
            for c in ids:
                out.setdefault(c, k.split("/")[0])
        return out

    @property
    def name(self) -> str:
        return self.manifest["name"]

    @property
    def version(self) -> str:
        return self.manifest["version"]

    @property
    def ref(self) -> str:
        """``NAME@VERSION`` (with ``:SUBSET`` when opened on a subset)."""
        return f"{self.name}@{self.version}" + (f":{self.subset}" if self.subset else "")

    @property
    def version_ref(self) -> str:
        """``NAME@VERSION`` of the whole version (lineage names versions, not subsets)."""
        return f"{self.name}@{self.version}"

    def _file(self, table: str) -> pq.ParquetFile:
        f = self._files.get(table)
        if f is None:
            p = self.path / f"{table}.parquet"
            try:
                f = open_parquet(p)
            except FileNotFoundError:
                raise Rad2InputError(f"missing {table} table", file=p) from None
            check_table_schema(f.schema_arrow.empty_table(), table, p)
            want = self.manifest["row_counts"][table]
            if f.metadata.num_rows != want:
                raise Rad2InputError(f"{table} table has {f.metadata.num_rows} rows, the manifest says {want}",
                                     file=p, field="row_counts")
            self._files[table] = f
        return f

    def verify(self) -> None:
        """Recompute the content hashes (each clip table's row groups, as written by
        :func:`rad2cli.data.write.write_dataset`, then the version over them, the subsets
        and the extra tables); raise :class:`Rad2InputError` naming the first file that does not match."""
        top = hashlib.sha256()
        want = self.manifest.get("table_hashes") or {}
        for t in self.tables:
            f = self._file(t)
            h = hashlib.sha256()
            for i in range(f.metadata.num_row_groups):
                hash_group(h, t, self._read_group(t, i).cast(SCHEMAS[t]))
            if h.hexdigest() != want.get(t):
                raise Rad2InputError(f"{t} table does not match its hash in the manifest",
                                     file=self.path / f"{t}.parquet", field="table_hashes")
            top.update(h.digest())
        subsets = self.subsets
        if subsets:
            top.update(json.dumps(subsets, sort_keys=True).encode())
        for tname in sorted(self.manifest.get("extra_tables") or []):
            check_name(tname, "table")
            p = self.path / f"{tname}.parquet"
            try:
                table = read_table(p)
            except FileNotFoundError:
                raise Rad2InputError(f"missing extra table {tname!r}", file=p) from None
            h = hashlib.sha256()
            hash_table(h, table)
            top.update(h.digest())
        if top.hexdigest()[:12] != self.version:
            raise Rad2InputError("content does not match the version hash", file=self.path / MANIFEST, field="version")

    def _read_group(self, table: str, i: int) -> pa.Table:
        p = self.path / f"{table}.parquet"
        f = self._file(table)
        try:
            return f.read_row_group(i)
        except READ_ERRORS as e:
            raise parquet_error(e, p) from None

    @property
    def clips_table(self) -> pd.DataFrame:
        """The clips table (one row per clip) as pandas."""
        if self._clips_df is None:
            p = self.path / "clips.parquet"
            f = self._file("clips")
            try:
                self._clips_df = f.read().to_pandas()
            except READ_ERRORS as e:
                raise parquet_error(e, p) from None
            self._pos = {cid: i for i, cid in enumerate(self._clips_df["clip_id"])}
            self._all_df = self._clips_df
            if self._subset_ids is not None:
                unknown = [c for c in self._subset_ids if c not in self._pos]
                if unknown:
                    raise Rad2InputError("subset names a clip that is not in the dataset", file=self.path / SUBSETS,
                                         clip=unknown[0], field="subsets")
                keep = set(self._subset_ids)
                self._clips_df = self._clips_df[self._clips_df["clip_id"].isin(keep)].reset_index(drop=True)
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
        self.clips_table  # noqa: B018  (loads the full table too)
        df = self._all_df
        k = self._chunk()
        rows = df.iloc[g * k:(g + 1) * k]
        tracks, mp = self._read_group("tracks", g), self._read_group("map", g)
        sig = self._read_group("signals", g) if "signals" in self.tables else None
        if ids is not None:
            rows = rows[rows["clip_id"].isin(ids)]
            sel = pa.array(ids, type=pa.string())
            tracks = tracks.filter(pc.is_in(tracks["clip_id"], value_set=sel))
            mp = mp.filter(pc.is_in(mp["clip_id"], value_set=sel))
            sig = None if sig is None else sig.filter(pc.is_in(sig["clip_id"], value_set=sel))
        return tables_to_clips(rows, tracks, mp, files={t: self.path / f"{t}.parquet" for t in self.tables},
                               signals=sig)

    def clip(self, clip_id: str) -> Clip:
        """One clip by id (reads one row group of each table)."""
        pos = self._index.get(clip_id)
        if pos is None:
            raise Rad2InputError(f"dataset {self.ref} has no clip {clip_id!r}", clip=clip_id, field="clip_id")
        return self._group_clips(pos // self._chunk(), [clip_id])[0]

    def __iter__(self) -> Iterator[Clip]:
        if self._subset_ids is not None:
            yield from self.clips(self.clip_ids)
            return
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
