"""Rerun recordings of runs (dataset clips, simulated rollouts, training curves) and the viewer.

A leaf package: nothing in ``rad2cli`` outside the CLI imports it, and it imports only
numpy, pyarrow, rerun and the plain dataclasses of ``rad2cli.data.clip`` /
``rad2cli.sim.trace`` (the latter only for type checking, so no torch is pulled in).

Entity layout of a ``recording.rrd`` (``<c>`` = escaped clip id, ``<r>`` = rollout index):

    world/...                       a dataset clip (``log_clip``), world metres
      map/<kind>                    static LineStrips2D per map kind
      agents/<kind>, ego            per-step boxes (closed polygons) on ``sim_time``
      ego_path                      static logged ego path
    sim/<c>/<r>/...                 a simulated rollout (``log_rollout``), world metres
      map/<kind>, agents/<kind>, ego, ego_path, ego_log, ego_log_path, candidates, chosen
    bev/<c>/<r>/reference|warped    colour composite of the BEV raster, pixel space
      .../ego, .../candidates       overlays in the same pixel space
    metrics/<c>/<r>/ttc|progress    Scalars on ``sim_time``
    events/<c>/<r>                  TextLog (WARN for collisions / off-road)
    train/<name>                    Scalars on ``train_step``

Public API: :class:`Recorder`, :func:`rerun_version`, :func:`log_clip`,
:func:`log_rollout`, :func:`log_training_scalars`, :func:`log_metrics_table`,
:func:`open_viewer`, :func:`command_for`, :func:`verify`, :func:`summary`,
:func:`is_truncated`. They are imported lazily so ``import rad2cli.viz`` is cheap.
"""

from __future__ import annotations

from typing import Any

_EXPORTS = {
    "Recorder": "recording",
    "rerun_version": "recording",
    "log_clip": "scene",
    "log_rollout": "scene",
    "bev_composite": "scene",
    "log_training_scalars": "training",
    "log_metrics_table": "training",
    "open_viewer": "viewer",
    "command_for": "viewer",
    "verify": "inspect",
    "summary": "inspect",
    "is_truncated": "inspect",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    # Lazy re-export: the CLI imports rad2cli.viz without paying for rerun until it is used.
    if name in _EXPORTS:
        import importlib

        module = importlib.import_module(f"{__name__}.{_EXPORTS[name]}")
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
