"""``rad2cli/rl/tables.py``: the model-selection score 2·Safety@1 + EP@1.0 and the paper's
Tab. 1 layout (safety metrics on the safety clips, efficiency metrics on the efficiency clips)."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from rad2cli.rl.tables import HEADLINE_EFFICIENCY, HEADLINE_SAFETY, composite, headline, selection_score


def _metrics() -> pd.DataFrame:
    rows = []
    for p, base in (("G + D", 0.1), ("pdm", 0.2)):
        for i, clips in enumerate(("all", "safety", "efficiency")):
            rows.append({"planner": p, "clips": clips, **{k: base + i + j / 10 for j, k in
                                                           enumerate(HEADLINE_SAFETY + HEADLINE_EFFICIENCY)}})
    rows.append({"planner": "il", "clips": "safety", **{k: 0.5 for k in HEADLINE_SAFETY + HEADLINE_EFFICIENCY}})
    return pd.DataFrame(rows)


def test_composite_is_two_safety_at_1_plus_ep_at_1_over_all_clips():
    m = _metrics()
    # G + D on "all": Safety@1 = 0.1 + 0.2, EP@1.0 = 0.1 + 0.5
    assert composite(m, "G + D") == pytest.approx(2 * 0.3 + 0.6)
    assert composite(m, "pdm") == pytest.approx(2 * 0.4 + 0.7)


def test_the_selection_score_can_count_leaving_the_road_as_unsafe():
    """Four clips: min TTC 2 s on road, 2 s off road, 0.5 s, and never in conflict but off
    road; ρ 1, 1, 0.5, 1.2. Ignoring the road Safety@1 = 3/4 and EP@1.0 = 3/4: P = 2.25, the
    metrics table's composite; with off-road unsafe Safety@1 = 1/4: P = 1.25."""
    import numpy as np

    from rad2cli.sim.results import metrics_table

    roll = pd.DataFrame({"planner": "rad2", "group": ["safety", "safety", "efficiency", "efficiency"],
                         "min_ttc": [2.0, 2.0, 0.5, np.inf], "collided": False, "at_fault": False,
                         "off_road": [False, True, False, True], "rho": [1.0, 1.0, 0.5, 1.2], "reward": 0.0})
    other = roll.assign(planner="il", off_road=False)
    both = pd.concat([roll, other], ignore_index=True)
    assert selection_score(both, "rad2") == pytest.approx(2.25) == composite(metrics_table(roll), "rad2")
    assert selection_score(both, "rad2", "fail") == pytest.approx(1.25)
    assert selection_score(both, "il", "fail") == pytest.approx(2.25)


def test_headline_takes_each_metric_from_its_own_subset():
    h = headline(_metrics())
    assert list(h.method) == ["G + D", "pdm", "il"]  # first-seen order
    assert list(h.columns) == ["method", *(f"safety {k}" for k in HEADLINE_SAFETY),
                               *(f"efficiency {k}" for k in HEADLINE_EFFICIENCY)]
    g = h.iloc[0]
    assert g["safety CR"] == pytest.approx(1.1) and g["safety Safety@2"] == pytest.approx(1.4)  # safety row, i = 1
    assert g["efficiency EP-Mean"] == pytest.approx(2.5) and g["efficiency EP@0.9"] == pytest.approx(2.7)  # i = 2
    il = h.iloc[2]  # no efficiency row: NaN there
    assert il["safety CR"] == 0.5 and all(math.isnan(il[f"efficiency {k}"]) for k in HEADLINE_EFFICIENCY)
