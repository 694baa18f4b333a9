"""Merge dataset versions into a new one: ``rad2 datasets merge A B … --name NAME``.

:func:`plan_merge` opens and checks the parents and works out the merged ids and
tables; :func:`write_merge` writes the merged version. The run that records a merge is
opened by the stage (:func:`rad2cli.recipes.ingest.merge_datasets`), which passes its id in.

Rows are copied: the clips of every parent are read and written again through
:func:`rad2cli.data.store.write_dataset` (staging folder, then one rename). A version is
the hash of its own tables, so a merged version that referenced its parents' files
would hash content it does not hold, and would break when a parent is removed; real
logs are small next to the models trained on them, so the copy costs little.

Lineage: the manifest's ``parents`` names every parent version, ``source`` is
``merge`` with the refs as given, and the extra table ``merge.parquet`` maps each clip
(``clip_id``) to its ``parent`` version and ``parent_clip_id``.

Clip ids: an id found in one parent only is kept; an id found in several is namespaced
in each of them as ``<parent name>/<id>`` (``<name>@<version>/<id>`` when two parents
share a name), so ids stay unique and a renamed clip still says where it came from.
The clip's ``source`` column (av2, womd, …) is kept as it was.

Subsets: each parent's subsets are carried over with the renamed ids (a parent opened
on a subset contributes only that subset's clips; a stored subset keeps the clips that
were merged); subsets of the same name in several parents are joined. Extra tables with
a ``clip_id`` column (e.g. ``curation``) are concatenated with the renamed ids; others
describe a parent as a whole and are left out (listed in the manifest's
``merge.dropped_tables``).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path
from typing import Iterator, NamedTuple

import pandas as pd
import pyarrow as pa

from rad2cli.data.clip import Clip
from rad2cli.data.dataset import Dataset
from rad2cli.data.parquet_io import read_table
from rad2cli.data.refs import open_dataset
from rad2cli.data.write import write_dataset
from rad2cli.errors import Rad2InputError
from rad2cli.events import Events
from rad2cli.paths import check_name

SOURCE = "merge"
MERGE_TABLE = "merge"
"""Extra table of a merged version: clip_id, parent (NAME@VERSION), parent_clip_id."""


def merged_ids(parents: list) -> list[dict[str, str]]:
    """Per parent (opened :class:`~rad2cli.data.store.Dataset`), its clip id → merged id."""
    names = Counter(ds.name for ds in parents)
    counts = Counter(c for ds in parents for c in ds.clip_ids)
    out = []
    for ds in parents:
        prefix = ds.name if names[ds.name] == 1 else ds.version_ref
        out.append({c: f"{prefix}/{c}" if counts[c] > 1 else c for c in ds.clip_ids})
    final = Counter(m for ids in out for m in ids.values())
    clash = [m for m, n in final.items() if n > 1]
    if clash:
        raise Rad2InputError("namespacing a colliding clip id gives an id another parent already has",
                             clip=clash[0], field="clip_id")
    return out


def _subsets(parents: list, ids: list[dict[str, str]]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for ds, m in zip(parents, ids):
        for k, v in ds.subsets.items():
            out.setdefault(k, []).extend(m[c] for c in v if c in m)
    return {k: list(dict.fromkeys(v)) for k, v in out.items() if v}


def _extra_tables(parents: list, ids: list[dict[str, str]]) -> tuple[dict[str, pa.Table], list[str]]:
    """Per-clip extra tables concatenated with merged ids, and the names of those left out."""
    frames: dict[str, list[pd.DataFrame]] = {}
    dropped = set()
    for ds, m in zip(parents, ids):
        for t in ds.manifest.get("extra_tables") or []:
            p = ds.path / f"{t}.parquet"
            try:
                df = read_table(p).to_pandas()  # page checksums verified, as the clips, tracks and map are
            except FileNotFoundError:
                raise Rad2InputError(f"missing extra table {t!r}", file=p) from None
            if "clip_id" not in df.columns or t == MERGE_TABLE:
                dropped.add(t)
                continue
            df = df[df["clip_id"].isin(m)]
            frames.setdefault(t, []).append(df.assign(clip_id=df["clip_id"].map(m)))
    tables = {t: pa.Table.from_pandas(pd.concat(v, ignore_index=True), preserve_index=False)
              for t, v in frames.items() if t not in dropped}
    return tables, sorted(dropped | (set(frames) - set(tables)))


def _clips(parents: list, ids: list[dict[str, str]]) -> Iterator[Clip]:
    for ds, m in zip(parents, ids):
        for clip in ds:
            new = m[clip.clip_id]
            yield clip if new == clip.clip_id else dataclasses.replace(clip, clip_id=new)


class MergePlan(NamedTuple):
    """A checked merge, ready to write (:func:`plan_merge`)."""

    name: str
    """The merged dataset's name."""
    parents: list[Dataset]
    """The parents, opened (on a subset where the ref names one)."""
    ids: list[dict[str, str]]
    """Per parent, its clip id → merged id (:func:`merged_ids`)."""
    tables: dict[str, pa.Table]
    """Extra tables of the merged version, ``merge.parquet`` included."""
    dropped: list[str]
    """Parents' extra tables left out (not per clip)."""
    root: Path | None
    """The datasets folder (None: ``$RAD2_HOME/datasets``)."""

    @property
    def refs(self) -> list[str]:
        """The parents' refs as opened (``NAME@VERSION[:SUBSET]``): the merge's source params."""
        return [ds.ref for ds in self.parents]

    @property
    def versions(self) -> list[str]:
        """The parents' versions (``NAME@VERSION``): the merged version's lineage."""
        return [ds.version_ref for ds in self.parents]

    @property
    def total(self) -> int:
        """Clips in the merged version."""
        return sum(len(m) for m in self.ids)

    @property
    def renamed(self) -> int:
        """Clip ids namespaced because several parents have them."""
        return sum(k != v for m in self.ids for k, v in m.items())


def plan_merge(refs: list[str], name: str, root_datasets=None) -> MergePlan:
    """Open and check the datasets ``refs`` (``NAME[@VERSION][:SUBSET]``, at least two, no
    version twice) to merge into dataset ``name``; nothing is written."""
    check_name(name, "dataset")
    if len(refs) < 2:
        raise Rad2InputError("merge needs at least two datasets", field="dataset")
    parents = [open_dataset(r, root_datasets) for r in refs]
    versions = [ds.version_ref for ds in parents]
    if len(set(versions)) != len(versions):
        dup = next(v for v in versions if versions.count(v) > 1)
        raise Rad2InputError(f"dataset version {dup} is named twice", field="dataset")
    ids = merged_ids(parents)
    tables, dropped = _extra_tables(parents, ids)
    tables[MERGE_TABLE] = pa.table({
        "clip_id": [v for m in ids for v in m.values()],
        "parent": [ds.version_ref for ds, m in zip(parents, ids) for _ in m],
        "parent_clip_id": [k for m in ids for k in m],
    })
    return MergePlan(name, parents, ids, tables, dropped, root_datasets)


def write_merge(plan: MergePlan, *, run_id: str | None = None, on_event: Events | None = None) -> Dataset:
    """Write the merged version of ``plan``, recording ``run_id`` as the run that wrote it.

    ``on_event`` (rad2cli.events) gets "advance" per clip; the caller announces the
    "stage" (``plan.total`` clips), as for :func:`~rad2cli.data.write.write_dataset`."""
    return write_dataset(plan.name, _clips(plan.parents, plan.ids), source=SOURCE, params={"parents": plan.refs},
                         parents=plan.versions, run_id=run_id, root=plan.root, on_event=on_event,
                         subsets=_subsets(plan.parents, plan.ids),
                         extra={"merge": {"renamed_clips": plan.renamed, "dropped_tables": plan.dropped}},
                         extra_tables=plan.tables)
