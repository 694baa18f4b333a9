"""Ingest logs into a versioned dataset, or merge datasets into a new one, as a run. Python entry
point of ``rad2 ingest`` and ``rad2 datasets merge``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Iterator

from rad2cli.data.clip import Clip
from rad2cli.data.merge import plan_merge, write_merge
from rad2cli.data.store import Dataset, write_dataset
from rad2cli.errors import Rad2InputError
from rad2cli.events import Events, emit
from rad2cli.tracking.runs import start_run

REAL_SOURCES = ("av2", "av2-sensor", "womd", "scenarionet")


def _reader(source: str) -> Callable[..., Iterator[Clip]]:
    if source == "av2":
        from rad2cli.data.sources.av2 import read
    elif source == "av2-sensor":
        from rad2cli.data.sources.av2_sensor import read
    elif source == "womd":
        from rad2cli.data.sources.womd import read
    elif source == "scenarionet":
        from rad2cli.data.sources.scenarionet import read
    else:
        raise Rad2InputError(f"unknown source {source!r}; expected synthetic or one of {REAL_SOURCES}", field="source")
    return read


def ingest_synthetic(name: str, num_clips: int, seed: int, *, root_runs=None, root_datasets=None,
                     on_event: Events | None = None, workers: int = 1) -> tuple[Dataset, str]:
    """Generate ``num_clips`` synthetic clips and write them as dataset ``name``.

    ``on_event`` (rad2cli.events): "stage" generating (``num_clips`` clips), then
    "advance" {"n": 1} as each clip is written."""
    from rad2cli.data.sources import synthetic

    if num_clips < 1:
        raise Rad2InputError("--clips must be at least 1", field="clips")
    params = {"clips": num_clips, "seed": seed}
    emit(on_event, "stage", name="generating", total=num_clips, unit="clips")
    with start_run("ingest synthetic", config=params, seed=seed, root=root_runs) as run:
        clips = _generate_parallel(num_clips, seed, workers) if workers > 1 else synthetic.generate(num_clips, seed)
        ds = write_dataset(name, clips, source="synthetic", params=params, run_id=run.id,
                           root=root_datasets, on_event=on_event)
        run.update(outputs={"datasets": [ds.ref]})
        run.log_metrics(0, {"clips": len(ds)})
        return ds, run.id


def _generate_parallel(num_clips: int, seed: int, workers: int) -> Iterator[Clip]:
    """Clips in index order from a process pool (clip i depends only on (seed, i))."""
    from concurrent.futures import ProcessPoolExecutor

    from rad2cli.data.sources.synthetic import generate_clip

    with ProcessPoolExecutor(max_workers=workers, initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
        yield from pool.map(generate_clip, range(num_clips), [seed] * num_clips, chunksize=16)


_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Pool-worker initializer: the worker gets SIGKILL when its parent dies (``kill -9`` of
    ``rad2 ingest`` included), so no orphan outlives it. Linux: ``prctl(PR_SET_PDEATHSIG)``;
    elsewhere a no-op. If the parent already died before the call, exit now."""
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent_pid:  # the parent died between fork and prctl
        os._exit(1)


def ingest_path(source: str, path: Path, name: str, *, root_runs=None, root_datasets=None,
                on_event: Events | None = None, verify_crc: bool = True) -> tuple[Dataset, str]:
    """Read real logs from a file or folder and write them as dataset ``name``.

    ``verify_crc`` (womd only): check each TFRecord payload's CRC-32C. ``on_event``
    (rad2cli.events): "stage" reading SOURCE (total unknown), then "advance" {"n": 1} per clip.
    """
    read = _reader(source)
    path = Path(path)
    if not path.exists():
        raise Rad2InputError("no such file or folder", file=path)
    params: dict = {"path": str(path.resolve())}
    kwargs: dict = {}
    if source == "womd":
        params["verify_crc"] = kwargs["verify_data_crc"] = bool(verify_crc)
    emit(on_event, "stage", name=f"reading {source}", total=None, unit="clips")
    with start_run(f"ingest {source}", config=params, root=root_runs) as run:
        ds = write_dataset(name, read(path, **kwargs), source=source, params=params, run_id=run.id,
                           root=root_datasets, on_event=on_event)
        run.update(outputs={"datasets": [ds.ref]})
        run.log_metrics(0, {"clips": len(ds)})
        return ds, run.id


FORMATS: dict[str, tuple[str, ...]] = {
    "av2": ("scenario_*.parquet",),
    "av2-sensor": ("annotations.feather",),
    "womd": ("*.tfrecord*",),
    "scenarionet": ("*.pkl",),
}
"""Source → the file names that mark its logs (what each reader looks for)."""
_INDEX_FILES = ("dataset_summary.pkl", "dataset_mapping.pkl")  # ScenarioNet indices, not scenarios


def detect_formats(path: Path) -> list[str]:
    """The sources whose logs are at ``path`` (a file, or a folder searched recursively), in
    :data:`FORMATS` order. AV2 forecasting and sensor logs under one path give ``av2``
    alone (its reader takes both). Raises Rad2InputError for a missing path or no known log."""
    from fnmatch import fnmatch

    path = Path(path)
    if not path.exists():
        raise Rad2InputError("no such file or folder", file=path)
    files = [path] if path.is_file() else [p for p in path.rglob("*") if p.is_file()]
    names = {p.name for p in files} - set(_INDEX_FILES)
    found = [s for s, pats in FORMATS.items() if any(fnmatch(n, pat) for n in names for pat in pats)]
    if "av2" in found and "av2-sensor" in found:
        found.remove("av2-sensor")
    if not found:
        raise Rad2InputError("unknown log format: no AV2 (scenario_*.parquet, annotations.feather), WOMD "
                             "(*.tfrecord*) or ScenarioNet (*.pkl) file", file=path)
    return found


def _slug(path: Path) -> str:
    import re

    stem = path.resolve().name.split(".")[0] if path.is_file() else path.resolve().name
    return re.sub(r"[^A-Za-z0-9_-]+", "-", stem).strip("-_") or "logs"


def auto_plan(paths: list[Path], name: str | None = None) -> list[tuple[str, Path, str]]:
    """(source, path, dataset name) per dataset ``rad2 ingest auto`` writes: one per path and
    format found there, named after the path (``-SOURCE`` added where a path holds several
    formats, ``NAME-`` before it when ``name`` is given, ``-2``… where names repeat); a lone
    dataset is named ``name`` itself. Every path is checked before anything is written."""
    plan = [(s, Path(p)) for p in paths for s in detect_formats(Path(p))]
    per_path = {p: sum(q == p for _, q in plan) for _, p in plan}
    if name is not None and len(plan) == 1:
        return [(plan[0][0], plan[0][1], name)]
    out, seen = [], set()
    for s, p in plan:
        base = (f"{name}-" if name else "") + _slug(p) + (f"-{s}" if per_path[p] > 1 else "")
        n, k = base, 2
        while n in seen or n == name:
            n, k = f"{base}-{k}", k + 1
        seen.add(n)
        out.append((s, p, n))
    return out


def ingest_auto(paths: list[Path], name: str | None = None, *, root_runs=None, root_datasets=None,
                on_event: Events | None = None, verify_crc: bool = True):
    """Detect each path's format and ingest it (see :func:`auto_plan` for the names); with
    several datasets and ``name``, also merge them into dataset ``name``.

    Returns ([(dataset, ingest run id)...], (merged dataset, merge run id) or None)."""
    from rad2cli.paths import check_name

    if not paths:
        raise Rad2InputError("name at least one path", field="path")
    if name is not None:
        check_name(name, "dataset")
    plan = auto_plan(list(paths), name)
    parts = [ingest_path(s, p, n, root_runs=root_runs, root_datasets=root_datasets, on_event=on_event,
                         verify_crc=verify_crc) for s, p, n in plan]
    merged = None
    if name is not None and len(parts) > 1:
        merged = merge_datasets([ds.ref for ds, _ in parts], name, root_runs=root_runs,
                                root_datasets=root_datasets, on_event=on_event)
    return parts, merged


def merge_datasets(refs: list[str], name: str, *, argv: list[str] | None = None, root_runs=None,
                   root_datasets=None, on_event: Events | None = None) -> tuple[Dataset, str]:
    """Write the clips of datasets ``refs`` (``NAME[@VERSION][:SUBSET]``, at least two) as a
    new version of dataset ``name`` (:mod:`rad2cli.data.merge`), as a ``datasets merge``
    run; returns (dataset, run id). Bad input is refused before the run opens.

    ``on_event`` (rad2cli.events): "stage" merging (total clips), "advance" per clip."""
    plan = plan_merge(refs, name, root_datasets)
    emit(on_event, "stage", name="merging", total=plan.total, unit="clips")
    with start_run("datasets merge", config={"datasets": plan.refs, "name": name},
                   parents={"datasets": plan.versions}, argv=argv, root=root_runs) as run:
        ds = write_merge(plan, run_id=run.id, on_event=on_event)
        run.update(outputs={"datasets": [ds.ref]})
        run.log_metrics(0, {"clips": len(ds), "renamed_clips": plan.renamed})
        return ds, run.id
