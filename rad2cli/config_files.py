"""Configs as files: a frozen dataclass config to and from TOML, and its fields' docs.

A run saves its resolved config as ``config.toml`` (:func:`write_toml`); ``--config FILE``
reads one back (:func:`read_toml`) as ``key=value`` overrides, so a file goes through the
same parser, checks and error messages as ``--set`` (:mod:`rad2cli.overrides`). TOML has
no null: a ``None`` value is written as the string ``"none"``, which that parser reads
back as None for an optional field. A nested dataclass (``PretrainConfig.model``) is a
table (``[model]``), read back as dotted keys (``model.d_model=...``); the keys of a group
marked flat (:data:`rad2cli.overrides.FLAT`: ``[execution]``) are read at the top level
too, as files written before the group existed have them. Keys outside the config (the
run's dataset, say) go in a ``[run]`` table.

:func:`resolve` is the one way settings are merged, for a new run and a resumed one:

    defaults < a resumed run's config < --config FILE.toml < --set KEY=VALUE < named options

:func:`from_dict` rebuilds a config from a run's recorded ``asdict`` (the resumed layer).

:func:`field_docs` reads each field's docstring (the string literal after it, the house
style) from the class source, so ``--help`` is generated, never hand-mirrored.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import math
import textwrap
import typing
from pathlib import Path
from typing import Any

from rad2cli.errors import Rad2InputError
from rad2cli.overrides import FLAT, apply_overrides, canonical_key, valid_keys


def field_docs(cls) -> dict[str, str]:
    """{field name: its docstring, whitespace collapsed} of a dataclass (empty where none),
    the fields of its dataclass bases included."""
    out: dict[str, str] = {}
    for c in reversed(cls.__mro__):
        if dataclasses.is_dataclass(c):
            out.update({k: v for k, v in _own_field_docs(c).items() if v or k not in out})
    return out


def _own_field_docs(cls) -> dict[str, str]:
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body
    out = {}
    for node, nxt in zip(body, body[1:] + [None]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            doc = ""
            if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
                doc = " ".join(nxt.value.value.split())
            out[node.target.id] = doc
    return out


def _toml_value(v: Any) -> str:
    if v is None:
        return '"none"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v), ensure_ascii=False)  # a JSON string is a valid TOML basic string


def _is_config(v: Any) -> bool:
    return dataclasses.is_dataclass(v) and not isinstance(v, type)


def _toml_lines(cfg, prefix: str = "") -> list[str]:
    """The fields of ``cfg`` with their docstrings as comments, then a ``[prefix.name]``
    table per nested dataclass field (TOML wants a table's plain keys before its sub-tables)."""
    docs = field_docs(type(cfg))
    lines, tables = [], []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        comment = ["# " + ln for ln in textwrap.wrap(docs.get(f.name, ""), 88)]
        if _is_config(v):
            tables.append((comment, prefix + f.name, v))
            continue
        lines += comment + [f"{f.name} = {_toml_value(v)}"]
    for comment, key, sub in tables:
        lines += ["", *comment, f"[{key}]", *_toml_lines(sub, key + ".")]
    return lines


def to_toml(cfg, run: dict[str, Any] | None = None) -> str:
    """TOML text of a dataclass config (each field with its docstring as a comment; a nested
    dataclass as a table), plus an optional ``[run]`` table."""
    lines = _toml_lines(cfg)
    if run:
        lines += ["", "[run]"] + [f"{k} = {_toml_value(v)}" for k, v in run.items()]
    return "\n".join(lines) + "\n"


def write_toml(path: Path, cfg, run: dict[str, Any] | None = None) -> None:
    """Write :func:`to_toml` atomically (a temporary file, then a rename)."""
    path = Path(path)
    tmp = path.with_suffix(".toml.tmp")
    tmp.write_text(to_toml(cfg, run))
    tmp.replace(path)


def _load(path: Path) -> dict:
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise Rad2InputError("config file not found", file=str(path), field="--config") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise Rad2InputError(f"not a TOML file: {str(e).splitlines()[0]}", file=str(path), field="--config") from None


def _as_text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return ",".join(_as_text(x) for x in v)
    return str(v)


def _flatten(data: dict, prefix: str = ""):
    for k, v in data.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}.")
        else:
            yield prefix + k, v


def read_toml(path: Path, cls) -> tuple[list[str], dict[str, Any]]:
    """(``key=value`` overrides for ``cls``, the ``[run]`` table) of a TOML config file; a
    table is a nested dataclass (its keys dotted). An unknown key is refused on one line
    naming the file and the key."""
    data = _load(Path(path))
    run = data.pop("run", {}) or {}
    if not isinstance(run, dict):
        raise Rad2InputError("[run] must be a table", file=str(path), field="run")
    pairs = list(_flatten(data))
    names = set(valid_keys(cls)) | {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(k for k, _ in pairs if canonical_key(cls, k) not in names)
    if unknown:
        raise Rad2InputError(f"unknown key {unknown[0]!r} (valid: {', '.join(sorted(valid_keys(cls)))})",
                             file=str(path), field=unknown[0])
    return [f"{k}={_as_text(v)}" for k, v in pairs], run


def _tuples(v: Any) -> Any:
    return tuple(_tuples(x) for x in v) if isinstance(v, (list, tuple)) else v


def from_dict(cls, data: Any):
    """A ``cls`` from a run's recorded config (an ``asdict`` of one, or a ``cls``): keys
    outside ``cls`` (the run's dataset, a removed option) ignored, missing ones default,
    nested dataclasses rebuilt, lists as tuples. One line naming ``cls`` if it does not fit."""
    if isinstance(data, cls):
        return data
    if not isinstance(data, dict):
        return cls()
    hints = typing.get_type_hints(cls)
    kw = {}
    for f in dataclasses.fields(cls):
        if f.metadata.get(FLAT) and not isinstance(data.get(f.name), dict):  # recorded before the group existed
            flat = {s.name: data[s.name] for s in dataclasses.fields(hints[f.name]) if s.name in data}
            data = {**data, f.name: flat} if flat else data
        if f.name in data:
            tp = hints.get(f.name)
            is_cfg = isinstance(tp, type) and dataclasses.is_dataclass(tp)
            kw[f.name] = from_dict(tp, data[f.name]) if is_cfg else _tuples(data[f.name])
    try:
        return cls(**kw)
    except (TypeError, ValueError) as err:
        raise Rad2InputError(f"stored config is invalid: {err}", field=cls.__name__) from None


def replace_nested(cfg, changes: dict[str, Any]):
    """A copy of ``cfg`` with ``changes`` ({field or dotted key: value}) applied, one
    :func:`dataclasses.replace` per level (cross-field checks see all of a level's changes)."""
    changes = {canonical_key(cfg, k): v for k, v in changes.items()}
    names = set(valid_keys(cfg)) | {f.name for f in dataclasses.fields(cfg)}
    unknown = sorted(set(changes) - names)
    if unknown:
        raise Rad2InputError(f"unknown {type(cfg).__name__} setting {unknown[0]!r}", field=unknown[0])
    top: dict[str, Any] = {}
    groups: dict[str, dict[str, Any]] = {}
    for key, v in changes.items():
        head, _, rest = key.partition(".")
        if rest:
            groups.setdefault(head, {})[rest] = v
        else:
            top[head] = v
    for head, sub in groups.items():
        top[head] = replace_nested(top.get(head, getattr(cfg, head)), sub)
    return dataclasses.replace(cfg, **top) if top else cfg


def resolve(cls, *, base: Any = None, config_file: Path | None = None, sets: list[str] = (),
            flags: dict[str, Any] | None = None):
    """(config, the file's ``[run]`` table) from the layers in order (module docstring).
    ``base``: a resumed run's recorded config (:func:`from_dict`); ``flags``: the named
    options given ({field or dotted key: value})."""
    cfg = from_dict(cls, base or {})
    run: dict[str, Any] = {}
    if config_file is not None:
        pairs, run = read_toml(config_file, cls)
        try:
            cfg = apply_overrides(cfg, pairs, option="--config")
        except Rad2InputError as e:
            raise Rad2InputError(e.message, file=str(config_file), field=e.field) from None
    cfg = apply_overrides(cfg, list(sets))
    if flags:
        cfg = replace_nested(cfg, flags)
    return cfg, run
