"""Runs on disk: ``runs/<run-id>/`` with run.json, metrics/, checkpoints/, artifacts.

A run is staged in ``runs/.staging/<id>/`` while it works and moved into place when it
ends, whatever the ending: finished, failed (an exception) or interrupted (Ctrl-C,
SIGTERM). Bad user input (:class:`Rad2InputError`) leaves no run behind. A process
killed outright leaves its staging folder with status ``running`` and a dead pid; the
registry reports it as ``killed``.

Metrics are appended in Parquet parts under ``metrics/`` at most a couple of seconds
after they are logged (:mod:`rad2cli.tracking.metrics_log`); ``run.json`` is written
only by the owning process, always atomically; user tags and notes go to
``tags.json`` (:mod:`rad2cli.tracking.tags`).
"""

from __future__ import annotations

import json
import os
import platform
import secrets
import shutil
import subprocess
import sys
import time
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path
from typing import Any, Iterator

from rad2cli import __version__
from rad2cli.errors import Rad2InputError
from rad2cli.paths import check_inside, check_name, is_inside, pid_alive, runs_dir
from rad2cli.tracking.metrics_log import METRICS_DIR, METRICS_SCHEMA, MetricsWriter, read_metrics_table
from rad2cli.tracking.tags import matches, read_tags, write_tags

STATUSES = ("running", "finished", "failed", "interrupted", "killed")
_PACKAGES = ("numpy", "pyarrow", "pandas", "torch", "opencv-python-headless", "rerun-sdk", "typer", "rich", "safetensors")


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def git_state() -> dict:
    """Commit and dirty flag of the rad2 source checkout, or nulls outside git."""
    src = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if commit.returncode != 0:
            return {"commit": None, "dirty": None}
        dirty = subprocess.run(["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
        return {"commit": commit.stdout.strip(), "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def package_versions() -> dict:
    out = {"python": platform.python_version(), "rad2cli": __version__}
    for p in _PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    return out


def numerics() -> dict:
    """What decides a run's float32 rounding besides the code and the seed: the linear
    backend (rad2cli.models.linear, ``RAD2_LINEAR``) and torch's intra-op thread count."""
    import torch

    from rad2cli.models.linear import active_backend

    return {"linear": active_backend(), "torch_threads": torch.get_num_threads()}


def _write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.parent / f".{path.name}.{secrets.token_hex(3)}.tmp"
    tmp.write_text(json.dumps(obj, indent=2, default=str))
    os.replace(tmp, path)


class Run:
    """A run being recorded. Use :func:`start_run`; log metrics, write artifacts under ``path``."""

    def __init__(self, root: Path, run_id: str, info: dict):
        self.root = root
        self.id = run_id
        self.info = info
        self.path = root / ".staging" / run_id
        self._log = MetricsWriter(self.path / METRICS_DIR)

    @property
    def checkpoints_dir(self) -> Path:
        d = self.path / "checkpoints"
        d.mkdir(exist_ok=True)
        return d

    @property
    def final_path(self) -> Path:
        return self.root / self.id

    def log_metrics(self, step: int, values: dict[str, float]) -> None:
        """Append one value per name at ``step``; on disk within ``FLUSH_EVERY_S`` (2 s)."""
        self._log.log(step, values)

    def flush_metrics(self) -> None:
        """Write the metrics logged so far now (one new part; nothing when none are pending)."""
        self._log.flush()

    def update(self, **fields) -> None:
        """Merge fields into run.json (e.g. results, dataset outputs)."""
        self.info.update(fields)
        _write_json_atomic(self.path / "run.json", self.info)

    def add_parent(self, kind: str, ref: str) -> None:
        parents = self.info.setdefault("parents", {"datasets": [], "runs": []})
        if ref not in parents.setdefault(kind, []):
            parents[kind].append(ref)
        _write_json_atomic(self.path / "run.json", self.info)

    def _end(self, status: str, error: str | None = None) -> None:
        with self._log.lock:  # the flush timer must not write while the folder moves
            self._log.close()
            self.info.update(status=status, end=_now(), error=error)
            _write_json_atomic(self.path / "run.json", self.info)
            os.rename(self.path, self.final_path)
            self.path = self.final_path
            self._log.folder = self.path / METRICS_DIR


def new_run_id(command: str) -> str:
    slug = "".join(ch if ch.isalnum() else "-" for ch in command).strip("-") or "run"
    return f"{time.strftime('%Y%m%d-%H%M%S')}-{slug}-{secrets.token_hex(2)}"


@contextmanager
def start_run(
    command: str,
    *,
    config: dict | None = None,
    seed: int | None = None,
    parents: dict | None = None,
    argv: list[str] | None = None,
    root: Path | None = None,
) -> Iterator[Run]:
    """Create a staged run; on exit mark it finished / failed / interrupted and move it into place."""
    root = Path(root) if root is not None else runs_dir()
    (root / ".staging").mkdir(parents=True, exist_ok=True)
    run_id = new_run_id(command)
    info = {
        "id": run_id,
        "command": command,
        "argv": list(argv if argv is not None else sys.argv),
        "status": "running",
        "start": _now(),
        "end": None,
        "config": config or {},
        "seed": seed,
        "git": git_state(),
        "packages": package_versions(),
        "numerics": numerics(),
        "parents": {"datasets": [], "runs": [], **(parents or {})},
        "pid": os.getpid(),
        "host": platform.node(),
        "error": None,
    }
    run = Run(root, run_id, info)
    run.path.mkdir(parents=True)
    _write_json_atomic(run.path / "run.json", info)
    try:
        yield run
    except Rad2InputError:
        run._log.discard()
        shutil.rmtree(run.path, ignore_errors=True)
        raise
    except KeyboardInterrupt:
        run._end("interrupted", "interrupted by the user")
        raise
    except BaseException as e:
        run._end("failed", f"{type(e).__name__}: {e}".splitlines()[0][:500])
        raise
    else:
        run._end("finished")


def _load_info(d: Path) -> dict | None:
    try:
        info = json.loads((d / "run.json").read_text())
    except (OSError, ValueError, RecursionError):  # ValueError: JSONDecodeError, UnicodeDecodeError
        return None
    if not isinstance(info, dict) or not isinstance(info.get("id"), str) or not info["id"]:
        return None
    if info.get("status") == "running" and not pid_alive(info.get("pid")):
        info["status"] = "killed"
    info["path"] = str(d)
    try:
        extra = read_tags(d)
    except Rad2InputError:
        extra = {"tags": {}, "notes": []}
    info["tags"], info["notes"] = extra["tags"], extra["notes"]
    return info


def list_runs(root: Path | None = None, command: str | None = None, status: str | None = None,
              tags: list[tuple[str, str | None]] | None = None) -> list[dict]:
    """Run infos (newest last), finished ones and those still staged.

    ``tags``: keep runs with all of these (KEY, VALUE) tags ((KEY, None): KEY is set).
    """
    root = Path(root) if root is not None else runs_dir()
    dirs = []
    if root.is_dir():
        dirs += [d for d in root.iterdir() if d.is_dir() and not d.name.startswith(".")]
        st = root / ".staging"
        if st.is_dir():
            dirs += [d for d in st.iterdir() if d.is_dir() and not d.name.startswith(".")]
    infos = [i for i in (_load_info(d) for d in dirs if is_inside(d, root)) if i is not None]
    if command:
        infos = [i for i in infos if i.get("command") == command or str(i.get("command", "")).startswith(command + " ")]
    if status:
        infos = [i for i in infos if i.get("status") == status]
    if tags:
        infos = [i for i in infos if matches(i.get("tags") or {}, tags)]
    return sorted(infos, key=lambda i: (i.get("start") or "", i["id"]))


def find_run(run_id: str, root: Path | None = None) -> dict:
    """A run's info by id or unique id prefix; ``path`` says where it is."""
    check_name(run_id, "run")
    root = Path(root) if root is not None else runs_dir()
    for d in (root / run_id, root / ".staging" / run_id):
        if (d / "run.json").is_file():
            info = _load_info(check_inside(d, root, "run"))
            if info is None:
                raise Rad2InputError("corrupt run.json", file=d / "run.json")
            return info
    hits = [i for i in list_runs(root) if i["id"].startswith(run_id)]
    if len(hits) == 1:
        return hits[0]
    if not hits:
        raise Rad2InputError(f"unknown run {run_id!r}", field="run")
    raise Rad2InputError(f"run id prefix {run_id!r} matches {len(hits)} runs", field="run")


def tag_run(run_id: str, set_tags: dict[str, str] | None = None, remove: list[str] | tuple = (),
            note: str | None = None, root: Path | None = None) -> tuple[dict, dict]:
    """Tag a run by id (or unique prefix); returns (run info, new tags).

    A live run may move from staging into place while it is being tagged: the write
    is retried once at the run's new location.
    """
    for attempt in range(3):
        info = find_run(run_id, root)
        try:
            return info, write_tags(Path(info["path"]), set_tags, remove, note)
        except FileNotFoundError:
            if attempt == 2:
                raise
            time.sleep(0.05)
    raise AssertionError("unreachable")


def read_metrics(run_path: Path):
    """A run's metrics as pandas (step, name, value), in logging order.

    Works on a live run (parts written so far) and on old runs with a single
    ``metrics.parquet``.
    """
    return read_metrics_table(run_path).to_pandas()


__all__ = ["METRICS_SCHEMA", "STATUSES", "Run", "find_run", "list_runs", "read_metrics", "start_run", "tag_run"]
