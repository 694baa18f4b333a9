"""Command-line options generated from a frozen dataclass config: one field, one option.

``config_parameters(RLConfig)`` gives one ``--field-name`` option per field (``--x/--no-x``
for a bool), with the field's docstring and default as its help. An option other than a
bool takes text that :func:`given` parses as ``--set`` does (:func:`rad2cli.overrides.parse_value`:
``--rule-labels none`` is None, ``--batches x`` one line naming the option). Every
option defaults to None, so :func:`given` can tell what the command line set without
typer's private APIs. :func:`resolve` (:func:`rad2cli.config_files.resolve`, shared with
the stages' resume) layers the sources, later over earlier:

    defaults < a resumed run's config < --config FILE.toml < --set KEY=VALUE < named options

A new config field thereby is a new option, a ``--set`` key, a ``config.toml`` line and a
``--help`` entry, with no edit here.

:func:`execution_parameters` are the options of :class:`rad2cli.backends.Execution`
(``--backend``, ``--ray-address``, ``--workers``, ``--device``), the one source of those
options for every command that takes them; :func:`with_parameters` adds generated options
to a command whose ``**kwargs`` receives them.
"""

from __future__ import annotations

import dataclasses
import inspect
import typing
from typing import Any, Optional

import typer

from rad2cli.config_files import field_docs, resolve
from rad2cli.overrides import FLAT, flat_keys, parse_value, resolve_key, type_name


def _is_flag(tp) -> bool:
    """A bool field (or bool | None): an ``--x/--no-x`` flag; every other field takes text."""
    return tp is bool or [a for a in typing.get_args(tp) if a is not type(None)] == [bool]


def option_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def config_parameters(cls, aliases: dict[str, tuple[str, ...]] | None = None, panel: str = "Settings", *,
                      only: tuple[str, ...] | None = None, skip: tuple[str, ...] = (),
                      notes: dict[str, str] | None = None) -> list[inspect.Parameter]:
    """Keyword parameters (typer options, default None) for every field of ``cls`` (those in
    ``only`` if given, less those in ``skip``); ``aliases``: extra option names per field
    (kept for earlier command lines); ``notes``: a sentence added to a field's help."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    aliases, notes = aliases or {}, notes or {}
    out = []
    for f in dataclasses.fields(cls):
        if f.metadata.get(FLAT):  # a group whose keys are flat options too (--backend for execution.backend)
            out += config_parameters(hints[f.name], aliases, panel, only=only, skip=skip, notes=notes)
            continue
        if (only is not None and f.name not in only) or f.name in skip:
            continue
        flag = _is_flag(hints[f.name])
        tp, metavar = (Optional[bool], None) if flag else (Optional[str], f"<{type_name(hints[f.name])}>")
        default = f.default if f.default is not dataclasses.MISSING else None
        names = [option_name(f.name), *aliases.get(f.name, ())]
        if flag:
            names = [f"{option_name(f.name)}/--no-{f.name.replace('_', '-')}"]
        shown = "none" if default is None else default
        help_ = " ".join([docs.get(f.name) or f.name, *([notes[f.name]] if f.name in notes else [])])
        help_ += "" if f.default is dataclasses.MISSING else f" (default: {shown})"
        out.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, annotation=tp,
                                     default=typer.Option(None, *names, help=help_, show_default=False,
                                                          metavar=metavar, rich_help_panel=panel)))
    return out


EXECUTION_PANEL = "Where it runs (Execution)"
"""The help panel of the :func:`execution_parameters`."""


def execution_parameters(*, only: tuple[str, ...] | None = None, skip: tuple[str, ...] = (),
                         notes: dict[str, str] | None = None, cls=None) -> list[inspect.Parameter]:
    """:func:`config_parameters` of :class:`rad2cli.backends.Execution` (or ``cls``, a
    subclass): one option per field, its docstring as help; ``only``/``skip``/``notes`` as
    there. A field added to ``Execution`` is an option of every command built on these."""
    from rad2cli.backends import Execution  # light: no torch, no Ray

    return config_parameters(cls or Execution, panel=EXECUTION_PANEL, only=only, skip=skip, notes=notes)


def with_parameters(fn, params: list[inspect.Parameter]):
    """``fn`` with ``params`` added to the signature typer reads (its own parameters become
    keyword-only; its ``**kwargs`` receives the added ones, None where not given)."""
    own = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in inspect.signature(fn).parameters.values()
           if p.kind is not inspect.Parameter.VAR_KEYWORD]
    fn.__signature__ = inspect.Signature(own + list(params))
    return fn


def given(cls, values: dict[str, Any]) -> dict[str, Any]:
    """The fields of ``cls`` set on the command line (not None) among ``values``, by dotted
    key (a :data:`~rad2cli.overrides.FLAT` group's options under its prefix), each text
    parsed to its field's type as a ``--set`` value is (``none`` → None for an optional field)."""
    names = {f.name for f in dataclasses.fields(cls)}
    flat = flat_keys(cls)
    out = {}
    for k, v in values.items():
        if (k in names or k in flat) and v is not None:
            key = flat.get(k, k)
            out[key] = parse_value(v, resolve_key(cls, key), option_name(k)) if isinstance(v, str) else v
    return out


__all__ = ["EXECUTION_PANEL", "config_parameters", "execution_parameters", "given", "option_name", "resolve",
           "with_parameters"]
