"""One override syntax for frozen (nested) dataclass configs: ``key.sub=value``.

Used by ``rad2 pretrain --model``, ``rad2 rl --set`` and ``rad2 ablate --grid``::

    apply_overrides(EvalConfig(), ["candidates=8", "replan_ttc_s=none"])
    apply_overrides(RLConfig(), ["h_reuse=4", "group_size=8"])

Values are parsed to the field's declared type:

=====================  ==========================================================
type                   accepted text
=====================  ==========================================================
``int``                ``8``, ``-3`` (not ``8.5``)
``float``              ``0.5``, ``1e-3``, ``inf``
``bool``               ``true/false``, ``yes/no``, ``on/off``, ``1/0``
``str``                anything (``Literal[...]``: one of the listed values)
``X | None``           ``none`` / ``null`` → None, else parsed as X
``tuple[X, ...]``      comma list ``16,32`` (an empty value is the empty tuple)
nested dataclass       reached through dots: ``env.h_reuse=4``
=====================  ==========================================================

An unknown key or a value that does not parse raises :class:`Rad2InputError` on one
line naming the key (and listing the valid keys); the config's own ``__post_init__``
checks run on the result, so a cross-field error surfaces too. Nothing is mutated: the
result is a new config built with :func:`dataclasses.replace`.

A grid (``KEY=V1,V2,...``, :func:`parse_grid`) separates its values with commas; for a
tuple-typed key the values are separated with ``;`` (``baselines=pdm;pdm,log_replay``).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Iterable, Literal, Union

from rad2cli.errors import Rad2InputError

_TRUE = {"true", "yes", "on", "1"}
_FALSE = {"false", "no", "off", "0"}
_NONE = {"none", "null"}


def _hints(cls) -> dict[str, Any]:
    """Resolved field types of a dataclass (string annotations evaluated)."""
    try:
        return typing.get_type_hints(cls)
    except Exception:  # an annotation that cannot be resolved: fall back to the raw ones
        return {f.name: f.type for f in dataclasses.fields(cls)}


def _is_dataclass_type(tp) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _field_type(cls, name: str):
    return _hints(cls).get(name, Any)


FLAT = "flat"
"""Field metadata key: ``field(..., metadata={FLAT: True})`` on a nested dataclass field
makes its keys settable without the prefix too (``backend`` for ``execution.backend``), so
settings grouped later keep their earlier flat names."""


def flat_keys(cfg_or_cls) -> dict[str, str]:
    """{flat key: its dotted key} of the nested fields marked :data:`FLAT` (none clash with
    a field of ``cfg_or_cls`` itself): ``{"backend": "execution.backend", ...}``."""
    cls = cfg_or_cls if isinstance(cfg_or_cls, type) else type(cfg_or_cls)
    own = {f.name for f in dataclasses.fields(cls)}
    out = {}
    for f in dataclasses.fields(cls):
        tp = _field_type(cls, f.name)
        if f.metadata.get(FLAT) and _is_dataclass_type(tp):
            out.update({s.name: f"{f.name}.{s.name}" for s in dataclasses.fields(tp) if s.name not in own})
    return out


def canonical_key(cfg_or_cls, key: str) -> str:
    """``key`` with the prefix of a :data:`FLAT` group added where it names one of its fields."""
    head, _, rest = key.partition(".")
    flat = flat_keys(cfg_or_cls)
    return flat[head] + (f".{rest}" if rest else "") if head in flat else key


def valid_keys(cfg_or_cls) -> list[str]:
    """Every settable dotted key of a dataclass (nested dataclasses expanded), in field order."""
    cls = cfg_or_cls if isinstance(cfg_or_cls, type) else type(cfg_or_cls)
    out = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints.get(f.name, Any)
        if _is_dataclass_type(tp):
            out += [f"{f.name}.{k}" for k in valid_keys(tp)]
        else:
            out.append(f.name)
    return out


def _optional_inner(tp):
    """``X | None`` / ``Optional[X]`` → X; anything else → None."""
    origin = typing.get_origin(tp)
    if origin is Union or (hasattr(types, "UnionType") and origin is types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) < len(typing.get_args(tp)) and len(args) == 1:
            return args[0]
    return None


def type_name(tp) -> str:
    """Readable name of a field type for messages (``int``, ``float or none``, ``tuple of int``)."""
    inner = _optional_inner(tp)
    if inner is not None:
        return f"{type_name(inner)} or none"
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        return f"comma list of {type_name(args[0])}" if args else "comma list"
    if origin is Literal:
        return "one of " + "/".join(str(a) for a in typing.get_args(tp))
    return getattr(tp, "__name__", str(tp))


def parse_value(raw: str, tp, key: str = "value"):
    """Parse the text ``raw`` to the type ``tp``; :class:`Rad2InputError` naming ``key`` if it does not fit."""
    text = raw.strip()

    def bad(why: str | None = None):
        return Rad2InputError(f"{key}: {raw!r} is not a valid {type_name(tp)}" + (f" ({why})" if why else ""), field=key)

    inner = _optional_inner(tp)
    if inner is not None:
        if text.lower() in _NONE:
            return None
        try:
            return parse_value(raw, inner, key)
        except Rad2InputError:
            raise bad() from None
    if tp is Any:
        return text
    if tp is bool:
        low = text.lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise bad()
    if tp is int:
        try:
            return int(text)
        except ValueError:
            raise bad() from None
    if tp is float:
        try:
            v = float(text)
        except ValueError:
            raise bad() from None
        if math.isnan(v):
            raise bad("nan")
        return v
    if tp is str:
        return text
    origin = typing.get_origin(tp)
    if origin is Literal:
        choices = typing.get_args(tp)
        for c in choices:
            if text == str(c):
                return c
        raise bad()
    if origin is tuple:
        args = typing.get_args(tp)
        parts = text.split(",") if text else []
        if not args:
            elem = [str] * len(parts)
        elif len(args) == 2 and args[1] is Ellipsis:
            elem = [args[0]] * len(parts)
        elif len(args) != len(parts):
            raise Rad2InputError(f"{key}: {raw!r} needs {len(args)} comma-separated values", field=key)
        else:
            elem = list(args)
        return tuple(parse_value(p, t, key) for p, t in zip(parts, elem))
    if _is_dataclass_type(tp):
        raise Rad2InputError(f"{key} is a group of settings: set {key}.<name>=VALUE "
                             f"({', '.join(key + '.' + k for k in valid_keys(tp))})", field=key)
    raise Rad2InputError(f"{key}: cannot set a field of type {type_name(tp)} from the command line", field=key)


def split_assignment(text: str, option: str = "--set", keys: Iterable[str] = ()) -> tuple[str, str]:
    """``"a.b=3"`` → ``("a.b", "3")``; one-line error without an ``=``."""
    key, sep, val = str(text).partition("=")
    key = key.strip()
    if not sep or not key:
        listed = ", ".join(keys)
        raise Rad2InputError(f"{option} takes KEY=VALUE" + (f" with KEY one of {listed}" if listed else "")
                             + f"; got {text!r}", field=option.lstrip("-"))
    return key, val


def resolve_key(cfg_or_cls, key: str, option: str = "--set"):
    """The declared type of the dotted ``key`` (or a :data:`FLAT` group's key without its
    prefix); unknown key → one-line error listing the valid keys."""
    cls = cfg_or_cls if isinstance(cfg_or_cls, type) else type(cfg_or_cls)
    tp: Any = cls
    for i, part in enumerate(canonical_key(cls, key).split(".")):
        if not _is_dataclass_type(tp) or part not in {f.name for f in dataclasses.fields(tp)}:
            raise Rad2InputError(f"{option} takes KEY=VALUE with KEY one of {', '.join(valid_keys(cls))}; "
                                 f"unknown key {key!r}", field=key)
        tp = _field_type(tp, part)
    return tp


def _replace_nested(cfg, changes: dict):
    """One :func:`dataclasses.replace` per dataclass level, so cross-field checks see all changes at once."""
    kw = {name: (_replace_nested(getattr(cfg, name), v) if isinstance(v, _Group) else v) for name, v in changes.items()}
    return dataclasses.replace(cfg, **kw)


class _Group(dict):
    """Changes to a nested dataclass field (distinguishes them from a dict-valued setting)."""


def apply_overrides(cfg, pairs: Iterable[str], *, option: str = "--set"):
    """A copy of the frozen dataclass ``cfg`` with each ``key.sub=value`` of ``pairs`` applied, in order.

    ``option`` names the flag in messages (``--model``, ``--set``, ``--grid``)."""
    if not dataclasses.is_dataclass(cfg) or isinstance(cfg, type):
        raise TypeError(f"apply_overrides needs a dataclass instance, got {type(cfg).__name__}")
    parsed = []
    keys = valid_keys(cfg)
    for p in pairs:
        key, raw = split_assignment(p, option, keys)
        tp = resolve_key(cfg, key, option)
        parsed.append((canonical_key(cfg, key), parse_value(raw, tp, key)))
    changes = _Group()
    for key, value in parsed:  # later assignments of the same key win
        *groups, name = key.split(".")
        level = changes
        for g in groups:
            level = level.setdefault(g, _Group())
        level[name] = value
    return _replace_nested(cfg, changes) if changes else cfg


def parse_grid(cfg_or_cls, spec: str, option: str = "--grid") -> tuple[str, list[str]]:
    """``"candidates=8,16"`` → ``("candidates", ["8", "16"])``, each value checked against the key's type.

    Values stay text (canonical ``key=value`` strings make the cell keys of an
    ablation); for a tuple-typed key the values are separated with ``;``."""
    key, raw = split_assignment(spec, option, valid_keys(cfg_or_cls))
    tp = resolve_key(cfg_or_cls, key, option)
    inner = _optional_inner(tp) or tp
    sep = ";" if typing.get_origin(inner) is tuple else ","
    values = [v.strip() for v in raw.split(sep)]
    if not raw.strip() or any(v == "" for v in values) and sep == ",":
        raise Rad2InputError(f"{option} {key}: give one or more values, e.g. {key}=V1,V2", field=key)
    if len(set(values)) != len(values):
        raise Rad2InputError(f"{option} {key}: a value is repeated in {raw!r}", field=key)
    for v in values:
        parse_value(v, tp, key)
    return key, values


__all__ = ["FLAT", "apply_overrides", "canonical_key", "flat_keys", "parse_grid", "parse_value", "resolve_key", "split_assignment", "type_name", "valid_keys"]
