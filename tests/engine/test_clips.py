"""Clip selection: all clips, or a seeded sample in dataset order, optionally one family."""

from __future__ import annotations

import pandas as pd
import pytest

from rad2cli.engine.clips import sample_ids, select_clips
from rad2cli.errors import Rad2InputError

IDS = [f"c{i}" for i in range(10)]


def test_a_sample_keeps_dataset_order_and_is_fixed_by_the_seed():
    s = sample_ids(IDS, 4, seed=0)
    assert len(s) == 4 and len(set(s)) == 4 and set(s) <= set(IDS)
    assert s == sorted(s, key=IDS.index)  # original order, not draw order
    assert s == sample_ids(IDS, 4, seed=0) == ["c2", "c4", "c5", "c7"]  # pinned: every stage's clip choice
    assert sample_ids(IDS, 4, seed=1) != s


def test_all_clips_when_no_sample_or_a_sample_as_large():
    assert sample_ids(IDS, None, 0) == IDS and sample_ids(IDS, 10, 0) == IDS and sample_ids(IDS, 99, 0) == IDS
    assert sample_ids(IDS, None, 0) is not IDS  # a copy
    with pytest.raises(Rad2InputError, match="--clips must be at least 1"):
        sample_ids(IDS, 0, 0)


class _Ds:
    ref = "toy@v1"
    clips_table = pd.DataFrame({"clip_id": IDS, "scenario": ["cut_in", "merge"] * 5})


def test_select_clips_filters_a_scenario_and_names_the_dataset_when_none_is_left():
    assert select_clips(_Ds(), None, 0) == IDS
    assert select_clips(_Ds(), None, 0, scenario="merge") == IDS[1::2]
    assert select_clips(_Ds(), 2, 0, scenario="merge") == sample_ids(IDS[1::2], 2, 0)
    with pytest.raises(Rad2InputError, match="dataset toy@v1 has no clips of scenario 'u_turn'"):
        select_clips(_Ds(), None, 0, scenario="u_turn")
