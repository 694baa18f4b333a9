"""Cut one clip's entities out of a run's recording (``rad2 view RUN --clip ID``)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from rad2cli.errors import Rad2InputError
from rad2cli.viz.inspect import rerun_executable, summary

_ROOTS = ("sim", "bev", "metrics", "events")


def _unescape(part: str) -> str:
    out, esc = [], False
    for ch in part:
        if esc:
            out.append(ch)
            esc = False
        elif ch == "\\":
            esc = True
        else:
            out.append(ch)
    return "".join(out)


def _split(path: str) -> list[str]:
    parts, cur, esc = [], [], False
    for ch in path.strip("/"):
        if esc:
            cur.append("\\" + ch)
            esc = False
        elif ch == "\\":
            esc = True
        elif ch == "/":
            parts.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
    parts.append("".join(cur))
    return parts


def clip_keys(rrd: Path) -> list[str]:
    """Scene keys (clip ids, possibly prefixed ``planner.``) present in a recording."""
    keys = set()
    for p in summary(rrd)["entities"]:
        parts = _split(p)
        if len(parts) >= 2 and parts[0] in _ROOTS:
            keys.add(_unescape(parts[1]))
    return sorted(keys)


def _matches(key: str, clip_id: str) -> bool:
    return key == clip_id or key.endswith("." + clip_id)


def filter_clip(rrd: Path, clip_id: str, out: Path) -> Path:
    """Write ``out``: the recording with every other clip's entities dropped."""
    keys = clip_keys(rrd)
    if not any(_matches(k, clip_id) for k in keys):
        raise Rad2InputError(f"recording has no clip {clip_id!r} (it has {', '.join(keys[:8]) or 'none'})",
                             file=rrd, clip=clip_id, field="clip")
    drop = []
    for p in summary(rrd)["entities"]:
        parts = _split(p)
        if len(parts) >= 2 and parts[0] in _ROOTS and not _matches(_unescape(parts[1]), clip_id):
            drop += ["--drop-entity", "/" + p.strip("/")]
    cmd = [str(rerun_executable()), "rrd", "filter", str(rrd), "-o", str(out)] + drop
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        raise Rad2InputError(f"rerun rrd filter failed: {r.stderr.strip().splitlines()[-1:]}", file=rrd)
    return out
