"""``rad2cli.recipes.loop.run_recipe``: the order of a recipe's calls, resume, the evaluation
cadence, the events, and cleanup after an error (a scripted recipe, no model)."""

from __future__ import annotations

from pathlib import Path

import pytest

from rad2cli.recipes.loop import run_recipe


class Scripted:
    """Units 1..``total``, evaluated every ``every``-th; records every call."""

    unit = "batch"

    def __init__(self, total: int, every: int, fail_at: int | None = None):
        self.total, self.every, self.fail_at = total, every, fail_at
        self.n, self.calls = 0, []

    def resume(self, ckpt_dir: Path) -> None:
        self.calls.append(("resume", ckpt_dir.name))
        self.n = 2

    def start(self) -> dict:
        self.calls.append("start")
        return {"total": self.total, "done": self.n}

    def done(self) -> bool:
        return self.n >= self.total

    def train_unit(self) -> dict:
        self.n += 1
        if self.n == self.fail_at:
            raise RuntimeError("boom")
        self.calls.append(("train", self.n))
        return {"loss": float(self.n)}

    def due(self) -> bool:
        return self.n % self.every == 0

    def evaluate(self) -> dict:
        self.calls.append(("evaluate", self.n))
        return {"val": 10.0 * self.n}

    def save(self, metrics: dict) -> dict:
        self.calls.append(("save", self.n, dict(metrics)))
        return {"batch": self.n, **metrics}

    def finish(self) -> None:
        self.calls.append("finish")

    def cleanup(self) -> None:
        self.calls.append("cleanup")


def test_units_are_trained_evaluated_when_due_saved_and_reported():
    r, events = Scripted(total=3, every=2), []
    run_recipe(r, lambda kind, info: events.append((kind, info)))
    assert r.calls == ["start", ("train", 1), ("save", 1, {"loss": 1.0}),
                       ("train", 2), ("evaluate", 2), ("save", 2, {"loss": 2.0, "val": 20.0}),
                       ("train", 3), ("save", 3, {"loss": 3.0}), "finish", "cleanup"]
    assert events == [("start", {"total": 3, "done": 0}), ("batch", {"batch": 1, "loss": 1.0}),
                      ("batch", {"batch": 2, "loss": 2.0, "val": 20.0}), ("batch", {"batch": 3, "loss": 3.0})]


def test_a_resumed_recipe_starts_after_its_checkpoint(tmp_path):
    r = Scripted(total=4, every=10)
    run_recipe(r, resume=tmp_path / "checkpoints")
    assert r.calls[:2] == [("resume", "checkpoints"), "start"]
    assert [c[1] for c in r.calls if isinstance(c, tuple) and c[0] == "train"] == [3, 4]


def test_cleanup_runs_after_an_error_and_nothing_is_saved_past_it():
    r = Scripted(total=5, every=1, fail_at=2)
    with pytest.raises(RuntimeError, match="boom"):
        run_recipe(r)
    assert r.calls[-1] == "cleanup" and "finish" not in r.calls
    assert [c[1] for c in r.calls if isinstance(c, tuple) and c[0] == "save"] == [1]
