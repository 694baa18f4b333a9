"""FIFO replay buffer of decision batches (paper Fig. "replay buffer", capacity 8).

A batch is a dict of equally long arrays, one row per decision point: keys to re-observe
it (scene_idx, step, pose, motion), the chosen trajectory and its score at collection
(old score), the candidates, the chosen index and its selection probability, the rollout's advantage and group weight, its objective (0 safety,
1 efficiency) and the OGO signals (min TTC over the latched interval, lag behind the
expert). Observations are never stored: they are re-warped from the keys.
"""

from __future__ import annotations

from collections import deque

import numpy as np

SAFETY, EFFICIENCY = 0, 1


class DecisionBuffer:
    """FIFO of at most ``capacity`` batches."""

    def __init__(self, capacity: int = 8):
        if capacity < 1:
            raise ValueError("buffer capacity must be at least 1")
        self.capacity = capacity
        self.batches: deque[dict[str, np.ndarray]] = deque()
        self.pushed = 0

    def push(self, batch: dict[str, np.ndarray]) -> None:
        n = {len(v) for v in batch.values()}
        if len(n) != 1:
            raise ValueError("a batch's arrays must all have one row per decision")
        self.batches.append(batch)
        self.pushed += 1
        while len(self.batches) > self.capacity:
            self.batches.popleft()

    def __len__(self) -> int:
        return sum(len(next(iter(b.values()))) for b in self.batches)

    @property
    def full_turnover(self) -> bool:
        """True right after every ``capacity``-th push (a full circulation: time for OGO)."""
        return self.pushed > 0 and self.pushed % self.capacity == 0

    def all(self) -> dict[str, np.ndarray]:
        """Every decision in the buffer, oldest first."""
        if not self.batches:
            return {}
        keys = self.batches[0].keys()
        return {k: np.concatenate([b[k] for b in self.batches]) for k in keys}

    def sample(self, n: int, rng: np.random.Generator, balance: bool = True) -> np.ndarray:
        """Row indices (≤ n) into :meth:`all`, half from each objective when both are present."""
        if not self.batches:
            return np.zeros(0, np.int64)
        objective = np.concatenate([b["objective"] for b in self.batches])  # not the whole buffer: only this
        total = len(objective)
        if not balance:
            return np.sort(rng.choice(total, size=min(n, total), replace=False))
        groups = [np.flatnonzero(objective == o) for o in (SAFETY, EFFICIENCY)]
        groups = [g for g in groups if len(g)]
        per = [n // len(groups) + (1 if i < n % len(groups) else 0) for i in range(len(groups))]
        picks = [rng.choice(g, size=min(k, len(g)), replace=False) for g, k in zip(groups, per)]
        return np.sort(np.concatenate(picks))

    def state(self) -> dict:
        """Plain arrays for a weights-only training state."""
        return {"pushed": self.pushed, "batches": [dict(b) for b in self.batches]}

    def load(self, state: dict) -> None:
        self.pushed = int(state["pushed"])
        self.batches = deque(dict(b) for b in state["batches"])
