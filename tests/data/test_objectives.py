"""The two objectives (``data/objectives``): each synthetic family leans toward the one it was
built to stress; real logs' tags, and unknown ones, are "other"."""

from __future__ import annotations

from rad2cli.data.objectives import OBJECTIVES, SCENARIO_OBJECTIVE, scenario_objective
from rad2cli.data.sources.synthetic.config import SCENARIOS


def test_each_family_stresses_one_objective():
    assert OBJECTIVES == ("safety", "efficiency") and set(SCENARIO_OBJECTIVE) == set(SCENARIOS)
    assert [scenario_objective(s) for s in ("lead_brake", "cut_in", "ped_crossing", "merge")] == ["safety"] * 4
    assert [scenario_objective(s) for s in ("slow_lead", "stop_and_go", "start_from_stop", "curve")] == [
        "efficiency"] * 4
    assert scenario_objective("unknown") == scenario_objective("") == "other"
