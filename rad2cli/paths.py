"""Where datasets and runs live, and what names are allowed."""

from __future__ import annotations

import os
import re
from pathlib import Path

from rad2cli.errors import Rad2InputError

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


def home() -> Path:
    """``$RAD2_HOME`` when set, else the current directory."""
    return Path(os.environ.get("RAD2_HOME") or os.getcwd())


def datasets_dir() -> Path:
    return home() / "datasets"


def runs_dir() -> Path:
    return home() / "runs"


def check_name(name: str, what: str) -> str:
    """Refuse names that could escape their folder (path separators, ``..``) or are empty."""
    if not name or "/" in name or "\\" in name or ".." in name or not _NAME.match(name):
        raise Rad2InputError(
            f"invalid {what} name {name!r}: use letters, digits, '_', '-' and '.', no path separators or '..'",
            field=what,
        )
    return name
