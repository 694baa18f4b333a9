"""Versioned clip datasets on disk: ``datasets/<name>/<version>/``.

A version is the content hash of the three tables. Writes stream clips in chunks into
``datasets/.staging/`` and rename the finished folder into place, so a crash or Ctrl-C
never leaves a partial version. Each table's row group ``i`` holds the same chunk of
clips in all three tables, which makes a single-clip read one row group per table.

This module is the data layer's front door; each concept lives in its own module:

- :mod:`rad2cli.data.layout`: what a version folder holds (tables, manifest fields,
  subset names) and the content hash;
- :mod:`rad2cli.data.write`: :func:`write_dataset`, one version written;
- :mod:`rad2cli.data.staging`: the staging folder, its owner file and the sweep;
- :mod:`rad2cli.data.dataset`: :class:`Dataset`, a version opened for reading;
- :mod:`rad2cli.data.refs`: ``NAME[@VERSION][:SUBSET]`` parsed, listed and opened.

The data layer records runs by id only (``write_dataset(run_id=...)``); the stage that
writes a dataset (:mod:`rad2cli.recipes.ingest`, :mod:`rad2cli.recipes.curate`) opens the run.
"""

from __future__ import annotations

from rad2cli.data.dataset import Dataset
from rad2cli.data.layout import (DEFAULT_CHUNK_CLIPS, MANIFEST, SUBSETS, TABLES, check_manifest, check_subset_name,
                                 hash_table)
from rad2cli.data.refs import DatasetRef, list_datasets, list_versions, open_dataset, parse_ref
from rad2cli.data.staging import sweep_staging
from rad2cli.data.write import write_dataset

__all__ = [
    "DEFAULT_CHUNK_CLIPS", "MANIFEST", "SUBSETS", "TABLES", "Dataset", "DatasetRef", "check_manifest",
    "check_subset_name", "hash_table", "list_datasets", "list_versions", "open_dataset", "parse_ref",
    "sweep_staging", "write_dataset",
]
