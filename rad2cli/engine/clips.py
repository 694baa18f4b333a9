"""Clip selection: which clips of a dataset a stage rolls out (all, or a seeded sample)."""

from __future__ import annotations

import numpy as np

from rad2cli.errors import Rad2InputError


def select_clips(ds, clips: int | None, seed: int, scenario: str | None = None) -> list:
    """Clip ids: all, or a seeded sample of ``clips`` of them (optionally one scenario family)."""
    df = ds.clips_table
    if scenario is not None:
        df = df[df.scenario == scenario]
    ids = list(df.clip_id)
    if not ids:
        raise Rad2InputError(f"dataset {ds.ref} has no clips" + (f" of scenario {scenario!r}" if scenario else ""),
                             field="clips")
    return sample_ids(ids, clips, seed)


def sample_ids(ids: list[str], n: int | None, seed: int) -> list[str]:
    """A seeded sample of ``n`` ids in their original order (all when n is None or ≥ len)."""
    if n is None:
        return list(ids)
    if n < 1:
        raise Rad2InputError("--clips must be at least 1", field="clips")
    if n >= len(ids):
        return list(ids)
    rng = np.random.default_rng(seed)
    return [ids[i] for i in sorted(rng.choice(len(ids), size=n, replace=False))]
