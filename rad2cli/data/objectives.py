"""The paper's two objectives and how a clip's scenario family leans toward one.

RL and curation split clips into *safety* (collision risk) and *efficiency* (sub-optimal
progress) subsets. The synthetic source's families are built to stress one objective
each, and ``rad2 curate --objective category`` (the default) takes a clip's objective
from its family before the outcome filter. Real logs carry no such tag ("other"): their
category comes from the logged expert's minimum TTC (``recipes.curate.clip_categories``).
"""

from __future__ import annotations

from rad2cli.data.sources.synthetic.config import EFFICIENCY_SCENARIOS, SAFETY_SCENARIOS

OBJECTIVES = ("safety", "efficiency")

SCENARIO_OBJECTIVE = {**{s: "safety" for s in SAFETY_SCENARIOS}, **{s: "efficiency" for s in EFFICIENCY_SCENARIOS}}
"""Objective each synthetic scenario family stresses."""


def scenario_objective(scenario: str) -> str:
    """"safety", "efficiency" or "other" for a scenario tag."""
    return SCENARIO_OBJECTIVE.get(scenario, "other")
