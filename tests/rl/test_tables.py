"""``rad2cli/rl/tables.py``: the model-selection score 2·Safety@1 + EP@1.0 and the paper's
Tab. 1 layout (safety metrics on the safety clips, efficiency metrics on the efficiency clips)."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from rad2cli.rl.tables import HEADLINE_EFFICIENCY, HEADLINE_SAFETY, composite, headline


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
