"""What an ablation varies: the grid of settings, its named presets and its cells.

Grid keys are dotted keys of :class:`~rad2cli.recipes.evaluate.EvalConfig` (``candidates``,
``h_reuse``, ...) or, with the ``rl.`` prefix, of :class:`~rad2cli.rl.config.RLConfig`;
the shared override syntax (:mod:`rad2cli.overrides`) parses and checks them. A grid's
cells are the product of its axes, in grid order.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from rad2cli.errors import Rad2InputError
from rad2cli.overrides import apply_overrides, parse_grid
from rad2cli.rl.config import RLConfig

CLIP_GROUPS = ("all", "safety", "efficiency", "other")
RL_PREFIX = "rl."

PRESETS: dict[str, tuple[tuple[str, tuple[str, ...]], ...]] = {
    # inference-time scaling (paper Tab. "candidate trajectories"): no training
    "M": (("candidates", ("8", "16", "32", "64", "128")),),
    # the inference-compute curve of the base's own sampler (DDIM or truncated, fixed at
    # pretraining): denoising steps K against quality, best-of-M ADE and decisions/s
    # (rad2cli.ablate.compute); run it on a DDIM and a truncated base for sampler × steps
    "sampler": (("sample_steps", ("1", "2", "4", "10")),),
    # the RL ablations of the paper; the keys name RLConfig fields (``rl.`` prefix)
    "pipeline": (("rl.pipeline", ("IL", "IL+OGO", "IL+OGO+IL", "IL+disc", "IL+OGO+IL+disc")),),
    "h_reuse": (("rl.h_reuse", ("2", "4", "8", "16")),),
    "filter": (("rl.filter", ("false", "true")),),
    "disc_init": (("rl.disc_init", ("random", "head")),),
    "group_size": (("rl.group_size", ("2", "4", "8")),),
    "entropy": (("rl.entropy", ("false", "true")),),
}
"""Named grids: preset → ((key, values), ...). Presets over ``rl.*`` keys train an rl run per cell."""

LABELLED_AXES: dict[str, dict[str, tuple[str, ...]]] = {
    # paper Tab. "training pipeline": which parts of the joint recipe run (IL = the base run; rows
    # without "disc" leave D untrained, so without the rule anchor too)
    "rl.pipeline": {
        "IL": ("rl.ogo=false", "rl.disc_rl=false", "rl.disc_init=head", "rl.rule_mix=0"),
        "IL+OGO": ("rl.ogo=true", "rl.il_mix=false", "rl.disc_rl=false", "rl.disc_init=head", "rl.rule_mix=0"),
        "IL+OGO+IL": ("rl.ogo=true", "rl.il_mix=true", "rl.disc_rl=false", "rl.disc_init=head", "rl.rule_mix=0"),
        "IL+disc": ("rl.ogo=false", "rl.disc_rl=true"),
        "IL+OGO+IL+disc": ("rl.ogo=true", "rl.il_mix=true", "rl.disc_rl=true"),
    },
}
"""Axes whose values are labels for several settings at once (not config keys themselves)."""


@dataclass(frozen=True)
class Cell:
    """One point of the grid: its ``key=value`` assignments in grid order (a labelled axis,
    :data:`LABELLED_AXES`, contributes its label here and its settings to :attr:`settings`)."""

    assignments: tuple[str, ...]

    @property
    def settings(self) -> tuple[str, ...]:
        out: list[str] = []
        for a in self.assignments:
            k, _, v = a.partition("=")
            out += LABELLED_AXES[k][v] if k in LABELLED_AXES else [a]
        return tuple(out)

    @property
    def label(self) -> str:
        return " ".join(self.assignments)

    def value(self, key: str) -> str:
        for a in self.assignments:
            k, _, v = a.partition("=")
            if k == key:
                return v
        raise KeyError(key)

    @property
    def rl(self) -> tuple[str, ...]:
        return tuple(a[len(RL_PREFIX):] for a in self.settings if a.startswith(RL_PREFIX))

    @property
    def eval(self) -> tuple[str, ...]:
        return tuple(a for a in self.settings if not a.startswith(RL_PREFIX))


@dataclass(frozen=True)
class AblateConfig:
    """What an ablation varies and how each cell is run and reported."""

    base: str
    """The run every cell starts from (a pretrain run)."""
    grid: tuple[tuple[str, tuple[str, ...]], ...]
    """(dotted key, values as text) per varied setting; cells are their product."""
    dataset: str | None = None
    """Evaluation dataset (e.g. a curated ``NAME:eval`` subset); None: the base run's."""
    clips: int | None = None
    """Evaluate a seeded sample of this many clips (None: all)."""
    seeds: int = 1
    """Seeds per cell (0 .. seeds-1, offset by ``seed``)."""
    seed: int = 0
    """First seed."""
    budget: int | None = None
    """Per-cell training budget handed to the runner (rl: batches); unused by eval."""
    clips_group: str = "all"
    """Closed-loop clip group reported: all, safety, efficiency or other."""
    planner: str | None = None
    """Planner row reported (None: the child's evaluated policy, its table's first row)."""
    eval_set: tuple[str, ...] = ()
    """Fixed EvalConfig overrides applied to every cell before the cell's own."""
    rl_set: tuple[str, ...] = ()
    """Fixed RL config overrides (``key=value``, no ``rl.`` prefix) applied to every rl cell
    before the cell's own (CLI: ``--set rl.KEY=VALUE``)."""

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise Rad2InputError("--seeds must be at least 1", field="seeds")
        if self.clips is not None and self.clips < 1:
            raise Rad2InputError("--clips must be at least 1", field="clips")
        if self.clips_group not in CLIP_GROUPS:
            raise Rad2InputError(f"--clips-group must be one of {', '.join(CLIP_GROUPS)}; got {self.clips_group!r}",
                                 field="clips_group")
        if not self.grid:
            raise Rad2InputError("nothing to vary: give --grid KEY=V1,V2 or --preset NAME", field="grid")
        keys = [k for k, _ in self.grid]
        if len(set(keys)) != len(keys):
            raise Rad2InputError(f"--grid names a key twice: {', '.join(keys)}", field="grid")
        if self.rl_set and self.runner != "rl":
            raise Rad2InputError("--set rl.* applies to rl cells; this grid varies no rl.* key", field="set")

    @property
    def runner(self) -> str:
        return "rl" if any(k.startswith(RL_PREFIX) for k, _ in self.grid) else "eval"

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.grid)

    def cells(self) -> list[Cell]:
        axes = [[f"{k}={v}" for v in vals] for k, vals in self.grid]
        return [Cell(tuple(c)) for c in itertools.product(*axes)]


def eval_config_cls():
    """:class:`~rad2cli.recipes.evaluate.EvalConfig`, imported when first needed (it brings torch)."""
    from rad2cli.recipes.evaluate import EvalConfig

    return EvalConfig


def check_preset_axis(key: str, values: tuple[str, ...], rl_config_cls=RLConfig) -> None:
    """A preset's key and values must exist in the config they name (checked like ``--grid``)."""
    if key in LABELLED_AXES:
        for a in {a for label in values for a in LABELLED_AXES[key][label]}:
            parse_grid(rl_config_cls, a[len(RL_PREFIX):], "--preset")
    elif key.startswith(RL_PREFIX):
        parse_grid(rl_config_cls, f"{key[len(RL_PREFIX):]}={','.join(values)}", "--preset")
    else:
        parse_grid(eval_config_cls(), f"{key}={','.join(values)}", "--preset")


def parse_grids(specs: list[str], preset: str | None = None, rl_config_cls=None) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """``--preset`` then each ``--grid KEY=V1,V2`` → ((key, values), ...), keys and values checked.

    ``rl.*`` keys are checked against ``rl_config_cls`` (default :class:`~rad2cli.rl.config.RLConfig`)."""
    rl_config_cls = rl_config_cls or RLConfig
    grid: list[tuple[str, tuple[str, ...]]] = []
    if preset is not None:
        if preset not in PRESETS:
            raise Rad2InputError(f"unknown preset {preset!r}; one of {', '.join(PRESETS)}", field="preset")
        for key, values in PRESETS[preset]:
            check_preset_axis(key, values, rl_config_cls)
            grid.append((key, tuple(values)))
    for spec in specs:
        if spec.partition("=")[0].strip().startswith(RL_PREFIX):
            k, values = parse_grid(rl_config_cls, spec[len(RL_PREFIX):], "--grid")
            grid.append((RL_PREFIX + k, tuple(values)))
        else:
            k, values = parse_grid(eval_config_cls(), spec, "--grid")
            grid.append((k, tuple(values)))
    return tuple(grid)


def eval_config(eval_set: tuple[str, ...], cell: Cell):
    """The EvalConfig of a cell: defaults, then the fixed ``eval_set``, then the cell's assignments."""
    return apply_overrides(eval_config_cls()(), [*eval_set, *cell.eval], option="--grid")


def cell_eval_config(cfg: AblateConfig, cell: Cell):
    """:func:`eval_config` with the ablation's fixed overrides."""
    return eval_config(cfg.eval_set, cell)
