"""Nested run configs as flat ``a.b.c`` keys (compare, query)."""

from __future__ import annotations

from typing import Any, Mapping


def flatten(obj: Mapping[str, Any], sep: str = ".", prefix: str = "") -> dict[str, Any]:
    """``{"model": {"dim": 64}, "lr": 1e-3}`` → ``{"model.dim": 64, "lr": 1e-3}``.

    Lists and other values are kept as they are; an empty dict becomes ``{}`` under its key.
    """
    out: dict[str, Any] = {}
    for k, v in obj.items():
        key = f"{prefix}{sep}{k}" if prefix else str(k)
        if isinstance(v, Mapping) and v:
            out.update(flatten(v, sep, key))
        else:
            out[key] = v
    return out
