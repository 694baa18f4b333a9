"""The one progress/events protocol of the long-running library functions.

Every long stage (``ingest_*``, ``write_dataset``, ``build_samples``, ``SampleSource``,
``pretrain``, ``evaluate``, ``simulate``, ``closed_loop``, ``curate``, ``train_rl``,
``ablate``, ``run_demo``) takes one keyword ``on_event: Events | None = None``: a callable
``on_event(kind, info)`` with ``kind`` one of :data:`KINDS` and ``info`` a dict holding at
least that kind's keys. None (the default) reports nothing. A function passes its
``on_event`` on to the stages it calls, so one callback sees a whole chain.

Kinds and their ``info`` keys:

=========  ===========================================================================
stage      ``name`` (str), ``total`` (int or None: unknown), ``unit`` (str, e.g. "clips"):
           a new stage with a counter of its own, starting at 0
advance    ``n`` (int): the current stage's counter moves up by n
status     ``text`` (str): what is being done now (a stage without a counter of its own;
           the current counter stays)
start      ``total``, ``done`` (int): a training loop starts, with its total of steps
           (pretrain) or batches (rl; None when bounded by minutes) and those already
           done (a resumed run); pretrain adds ``train_samples``, ``val_samples``
step       ``step``, ``loss``, ``epoch``: pretrain's optimiser step done
epoch      ``epoch`` and the validation metrics (``val/ade``, ``val/fde``, ``val/min...``):
           pretrain's epoch validated and checkpointed
batch      ``batch`` and the batch's metrics (``rollout/reward_mean``,
           ``rollout/collision_rate``, ...): an RL batch done
=========  ===========================================================================

Callers own the stage names; inner helpers (``write_dataset``, ``closed_loop``,
``SampleSource``) only ``advance`` the stage their caller opened. The CLI shows events on
its progress reporter through :func:`rad2cli.cli.progress.progress_events`. Inner-loop
observers (a rollout's ``on_step``, ``run_closed_loop``'s observers, a backend's
``on_result``) are not progress callbacks and keep their own shapes.
"""

from __future__ import annotations

from typing import Callable

Events = Callable[[str, dict], None]
"""``on_event(kind, info)``: see the module docstring."""

KINDS: dict[str, tuple[str, ...]] = {
    "stage": ("name", "total", "unit"),
    "advance": ("n",),
    "status": ("text",),
    "start": ("total", "done"),
    "step": ("step", "loss", "epoch"),
    "epoch": ("epoch",),
    "batch": ("batch",),
}
"""Each kind and the keys its ``info`` always holds (it may hold more)."""


def null(kind: str, info: dict) -> None:
    """The callback that ignores every event."""


def emit(on_event: Events | None, kind: str, /, **info) -> None:
    """``on_event(kind, info)`` (nothing when ``on_event`` is None); ``info`` may hold any
    string keys (``emit(f, "epoch", **{"epoch": 0, "val/ade": 1.2})``)."""
    if on_event is not None:
        on_event(kind, info)
