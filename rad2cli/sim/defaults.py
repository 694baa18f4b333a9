"""Defaults shared by every stage that simulates (sim, eval, curate, rl), in one place.

No imports: the CLI reads these for its option defaults without loading the simulator.
"""

H_REUSE = 8
"""Latched execution length (steps of 0.1 s), the paper's value (Sec. 4, Tab. 4)."""

AGENTS = "log"
"""Other road users: "log" (replay, the paper's BEV-Warp) or "idm" (reactive vehicles)."""
