"""Read recordings back: verify, summarise, and detect ones cut short by a killed process.

A recording closed by :meth:`Recorder.close` ends with an RRD footer (chunk manifest)
whose last 12 bytes are ``b"RRF2FOOT"`` + a u32 version. A process killed while writing
leaves the chunks written so far but no footer: ``rerun rrd verify`` then fails with
"Missing RRD footer", ``RrdReader.store()`` refuses it, but ``RrdReader.stream()`` still
reads the complete messages — so :func:`summary` works on a truncated file (the viewer
opens it too), and :func:`is_truncated` tells the two apart.

Rerun's decoder can abort the whole process on some damaged files (a Rust panic in a
worker thread, e.g. an Arrow buffer length forged by a bit flip). So each file is first
decoded once in a child process (:func:`probe`); only a file the child survived is read
here, and a crash becomes a one-line :class:`~rad2cli.errors.Rad2InputError`.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

FOOTER_MAGIC = b"RRF2FOOT"
HEADER_MAGIC = b"RRF2"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def rerun_executable() -> Path:
    """The ``rerun`` binary shipped inside the rerun-sdk wheel (``rerun_cli/rerun``)."""
    import importlib.util
    import shutil

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).parent / "rerun"
        if exe.exists():
            return exe
    found = shutil.which("rerun")
    if found:
        return Path(found)
    raise FileNotFoundError("the rerun executable was not found (pip install rerun-sdk)")


def _require(rrd: Path | str) -> Path:
    from rad2cli.errors import Rad2InputError

    p = Path(rrd)
    if not p.is_file():
        raise Rad2InputError("recording not found", file=p)
    return p


def verify(rrd: Path | str, timeout_s: float = 120.0) -> tuple[bool, str]:
    """``rerun rrd verify``: (ok, one-line message)."""
    p = _require(rrd)
    proc = subprocess.run(
        [str(rerun_executable()), "rrd", "verify", str(p)],
        capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL,
    )
    lines = [_ANSI.sub("", line).strip() for line in (proc.stderr + "\n" + proc.stdout).splitlines()]
    # keep the verdict lines, not INFO logging or the first-run analytics banner
    keep = [line for line in lines if line and (line.startswith('"') or "verified" in line or line.startswith("Error"))]
    msg = "; ".join(keep) if keep else (lines[-1] if lines else f"exit code {proc.returncode}")
    return proc.returncode == 0, msg


def _is_reader_error(err: BaseException) -> bool:
    """Errors Rerun's reader raises for a damaged file (its Rust panics arrive as
    ``pyo3_runtime.PanicException``, a BaseException)."""
    return isinstance(err, (RuntimeError, ValueError, OSError, EOFError)) or type(err).__name__ == "PanicException"


def _unreadable(p: Path, err: BaseException):
    from rad2cli.errors import Rad2InputError

    detail = (str(err).strip().splitlines() or [type(err).__name__])[0]
    detail = detail.replace(f"Failed to read RRD file at {p}: ", "")[:200]
    return Rad2InputError(f"recording is damaged and cannot be read: {detail}", file=p)


_PROBE = r"""
import json, sys, warnings
warnings.simplefilter("ignore")
from rerun.chunk import RrdReader

def first_line(e):
    return (str(e).strip().splitlines() or [type(e).__name__])[0][:300]

out = {}
try:
    r = RrdReader(sys.argv[1])
    if r.recordings():
        r.stream().to_chunks()
    r.blueprints()
    out["decode"] = "ok"
except BaseException as e:
    out["decode"] = first_line(e)
try:
    r = RrdReader(sys.argv[1])
    if r.recordings():
        r.store()
    out["store"] = "ok"
except BaseException as e:
    out["store"] = first_line(e)
print(json.dumps(out))
"""
_probe_cache: dict[tuple, dict] = {}


def probe(rrd: Path | str, timeout_s: float = 120.0) -> dict:
    """Decode the file in a child process: ``{"decode": "ok" | error, "store": "ok" |
    error}``, or ``{"crashed": how}`` when Rerun's reader killed the child. Cached per
    (path, size, mtime)."""
    p = Path(rrd)
    st = p.stat()
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _probe_cache:
        env = {**os.environ, "RUST_BACKTRACE": "0", "RUST_LOG": "off"}
        try:
            proc = subprocess.run([sys.executable, "-c", _PROBE, str(p)], capture_output=True, text=True,
                                  timeout=timeout_s, stdin=subprocess.DEVNULL, env=env)
            lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
            if proc.returncode == 0 and lines:
                res = json.loads(lines[-1])
            else:
                panic = [ln for ln in proc.stderr.splitlines() if "panicked" in ln or ln.startswith("Error")]
                res = {"crashed": f"exit {proc.returncode}" + (f": {panic[-1][:200]}" if panic else "")}
        except subprocess.TimeoutExpired:
            res = {"crashed": f"no answer in {timeout_s:g} s"}
        if len(_probe_cache) > 256:
            _probe_cache.clear()
        _probe_cache[key] = res
    return _probe_cache[key]


def _chunks(p: Path):
    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings():
            # a footer-less (truncated) file warns "legacy format"; we read it anyway
            warnings.simplefilter("ignore")
            reader = RrdReader(p)
            stores = reader.recordings()
            chunks = reader.stream().to_chunks() if stores else []
    except BaseException as err:
        if _is_reader_error(err):
            raise _unreadable(p, err) from None
        raise
    return reader, stores, chunks


def summary(rrd: Path | str) -> dict:
    """What a recording holds, read with Rerun's own reader (a damaged file raises
    :class:`~rad2cli.errors.Rad2InputError`).

    Returns ``{"path", "application_id", "recording_id", "num_blueprints", "num_chunks",
    "timelines": [..], "truncated": bool, "entities": {path: {"rows": temporal rows,
    "static_rows": n, "timelines": [..]}}}``. Entity paths are as logged, without the
    leading ``/``; Rerun's internal ``__properties`` entities are included."""
    p = _require(rrd)
    pr = probe(p)
    if "crashed" in pr:
        from rad2cli.errors import Rad2InputError

        raise Rad2InputError(f"recording is damaged: Rerun's reader crashed on it ({pr['crashed']})", file=p)
    reader, stores, chunks = _chunks(p)
    entities: dict[str, dict] = {}
    timelines: set[str] = set()
    for ch in chunks:
        path = ch.entity_path.lstrip("/")
        e = entities.setdefault(path, {"rows": 0, "static_rows": 0, "timelines": set()})
        if ch.is_static:
            e["static_rows"] += ch.num_rows
        else:
            e["rows"] += ch.num_rows
            names = set(ch.timeline_names)
            e["timelines"] |= names
            timelines |= names
    for e in entities.values():
        e["timelines"] = sorted(e["timelines"])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            num_blueprints = len(reader.blueprints())
    except BaseException as err:
        if _is_reader_error(err):
            raise _unreadable(p, err) from None
        raise
    return {
        "path": str(p),
        "application_id": stores[0].application_id if stores else None,
        "recording_id": stores[0].recording_id if stores else None,
        "num_blueprints": num_blueprints,
        "num_chunks": len(chunks),
        "timelines": sorted(timelines),
        "truncated": is_truncated(p),
        "entities": dict(sorted(entities.items())),
    }


def is_truncated(rrd: Path | str) -> bool:
    """True when the recording was cut short: no RRD header, no footer at the end, or a
    footer whose manifest Rerun cannot read. (A file written with ``write_footer=False``
    also counts as truncated; rad2 never writes those.)"""
    p = _require(rrd)
    size = p.stat().st_size
    if size < len(HEADER_MAGIC) + 12:
        return True
    with p.open("rb") as f:
        head = f.read(len(HEADER_MAGIC))
        f.seek(size - 12)
        tail = f.read(12)
    if head != HEADER_MAGIC or tail[:8] != FOOTER_MAGIC:
        return True
    # store() needs the manifest: it fails when the footer is damaged
    return probe(p).get("store") != "ok"
