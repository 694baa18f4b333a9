"""The embedded synthetic log source: procedural roads, IDM/MOBIL traffic, pedestrians
and scenario families, with an expert ego driver that never collides.

Clip ``i`` of seed ``s`` depends only on ``(s, i)`` (its generator is
``numpy.random.default_rng([s, i])``), so clips can be generated in any order or in
parallel. Modules: :mod:`.config` (parameters, family names), :mod:`.roads` (Frenet
geometry), :mod:`.layouts` (road layouts and map elements), :mod:`.traffic` (the
vectorised simulator), :mod:`.scene` and :mod:`.scenarios` (placing agents),
:mod:`.realise` (simulate, log, collision guarantee), :mod:`.boxes` (overlap tests).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from rad2cli.data.clip import Clip
from rad2cli.errors import Rad2InputError

from .config import EFFICIENCY_SCENARIOS, SAFETY_SCENARIOS, SCENARIOS, SyntheticConfig
from .realise import realise
from .scenarios import BUILDERS

__all__ = ["SCENARIOS", "SAFETY_SCENARIOS", "EFFICIENCY_SCENARIOS", "SyntheticConfig", "generate",
           "generate_clip", "scenario_of"]


def scenario_of(index: int, config: SyntheticConfig = SyntheticConfig()) -> str:
    """Family of clip ``index``: families cycle over indices, so any 8 consecutive clips
    cover all of them (with the default families)."""
    return config.scenarios[index % len(config.scenarios)]


def generate_clip(index: int, seed: int, config: SyntheticConfig = SyntheticConfig()) -> Clip:
    """Clip ``index`` of the synthetic dataset with ``seed`` (id ``syn-<seed>-<index:05d>``)."""
    if index < 0 or seed < 0:
        raise Rad2InputError(f"clip index {index} and seed {seed} must be non-negative", field="seed")
    rng = np.random.default_rng([seed, index])
    scene = BUILDERS[scenario_of(index, config)](rng, config)
    return realise(scene, f"syn-{seed}-{index:05d}")


def generate(num_clips: int, seed: int, config: SyntheticConfig = SyntheticConfig()) -> Iterator[Clip]:
    """Clips 0 .. num_clips-1 of ``seed``, lazily."""
    if num_clips < 0:
        raise Rad2InputError(f"number of clips {num_clips} must be >= 0", field="clips")
    for i in range(num_clips):
        yield generate_clip(i, seed, config)
