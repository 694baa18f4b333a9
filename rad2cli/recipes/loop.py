"""The one training loop of the recipes (``rad2 pretrain``, ``rad2 rl``), as torchtune's.

A recipe (:class:`Recipe`) is built and set up by its stage, then :func:`run_recipe` holds
the rest in one place: resume from a run's checkpoints, the loop (a unit of training —
an epoch of pretraining, a batch of RL — then the evaluation when it is due, then its
metrics logged and the checkpoint saved, every unit), the end of training and the
cleanup. An interruption (Ctrl-C, a crash) leaves the last saved checkpoint; the stage's
run (:func:`rad2cli.tracking.runs.start_run`) marks itself interrupted or failed, and
``--resume`` continues from that checkpoint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from rad2cli.events import Events, emit


class Recipe(Protocol):
    """What :func:`run_recipe` drives. ``unit``: the progress event sent after each unit
    ("epoch", "batch")."""

    unit: str

    def resume(self, ckpt_dir: Path) -> None:
        """Restore weights, optimisers, random states and counters from a run's checkpoints."""

    def start(self) -> dict:
        """The "start" event's info (``total``, ``done``, …); the budget's clock starts."""

    def done(self) -> bool:
        """Whether the budget (units, steps, minutes) is spent."""

    def train_unit(self) -> dict:
        """Train one unit (an epoch, a batch); its metrics."""

    def due(self) -> bool:
        """Whether the evaluation runs after this unit."""

    def evaluate(self) -> dict:
        """Evaluation metrics."""

    def save(self, metrics: dict) -> dict:
        """Log the unit's metrics and save the checkpoint; the progress event's info."""

    def finish(self) -> None:
        """After the last unit: final logs and state."""

    def cleanup(self) -> None:
        """Release what the recipe holds open (recordings), also after an error."""


def run_recipe(recipe: Recipe, on_event: Events | None = None, *, resume: Path | None = None) -> None:
    """Resume (from ``resume``, a run's checkpoints folder), train unit by unit until the
    budget is spent, finish; ``recipe.cleanup()`` in any case. ``on_event``
    (rad2cli.events): "start", then ``recipe.unit`` after every unit."""
    try:
        if resume is not None:
            recipe.resume(resume)
        emit(on_event, "start", **recipe.start())
        while not recipe.done():
            metrics = recipe.train_unit()
            if recipe.due():
                metrics.update(recipe.evaluate())
            emit(on_event, recipe.unit, **recipe.save(metrics))
        recipe.finish()
    finally:
        recipe.cleanup()
