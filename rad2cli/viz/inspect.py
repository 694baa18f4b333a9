"""Read recordings back: verify, summarise, and detect ones cut short by a killed process.

A recording closed by :meth:`Recorder.close` ends with an RRD footer (chunk manifest)
whose last 12 bytes are ``b"RRF2FOOT"`` + a u32 version. A process killed while writing
leaves the chunks written so far but no footer: ``rerun rrd verify`` then fails with
"Missing RRD footer", ``RrdReader.store()`` refuses it, but ``RrdReader.stream()`` still
reads the complete messages — so :func:`summary` works on a truncated file (the viewer
opens it too), and :func:`is_truncated` tells the two apart without shelling out.
"""

from __future__ import annotations

import re
import subprocess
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


def _chunks(p: Path):
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        # a footer-less (truncated) file warns "legacy format"; we read it anyway
        warnings.simplefilter("ignore")
        reader = RrdReader(p)
        stores = reader.recordings()
        chunks = reader.stream().to_chunks() if stores else []
    return reader, stores, chunks


def summary(rrd: Path | str) -> dict:
    """What a recording holds, read with Rerun's own reader.

    Returns ``{"path", "application_id", "recording_id", "num_blueprints", "num_chunks",
    "timelines": [..], "truncated": bool, "entities": {path: {"rows": temporal rows,
    "static_rows": n, "timelines": [..]}}}``. Entity paths are as logged, without the
    leading ``/``; Rerun's internal ``__properties`` entities are included."""
    p = _require(rrd)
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
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        num_blueprints = len(reader.blueprints())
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
    try:
        from rerun.chunk import RrdReader

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            reader = RrdReader(p)
            if reader.recordings():
                reader.store()  # needs the manifest: raises if the footer is damaged
    except Exception:
        return True
    return False
