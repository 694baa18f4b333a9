"""One clip in memory (``data/clip``): the kinds and signal states in their documented order
(WOMD's enum), what each state means to a driver, and the clip's derived properties."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rad2cli.data.clip import (
    MAP_KINDS,
    SIGNAL_CLASS_OF_STATE,
    SIGNAL_CLASSES,
    SIGNAL_STATES,
    TRACK_KINDS,
    TrafficSignal,
)


def test_kinds_and_states_in_their_documented_order():
    assert TRACK_KINDS == ("vehicle", "pedestrian", "cyclist", "static")
    assert MAP_KINDS[-1] == "drivable_area" and "route" in MAP_KINDS and len(MAP_KINDS) == 6
    assert SIGNAL_STATES.index("unknown") == 0 and SIGNAL_STATES.index("flashing_caution") == 8
    assert len(SIGNAL_CLASS_OF_STATE) == len(SIGNAL_STATES) and SIGNAL_CLASSES == ("unknown", "stop", "caution", "go")


def test_signal_classes_count_arrows_as_their_colour_and_a_flashing_red_as_unknown():
    s = TrafficSignal("1", "lane", 0.0, 0.0, np.arange(9, dtype=np.int8))
    got = [SIGNAL_CLASSES[k] for k in s.classes()]
    assert got == ["unknown", "stop", "caution", "go", "stop", "caution", "go", "unknown", "caution"]
    assert s.classes().dtype == np.int8


def test_derived_properties(clip_factory):
    c = clip_factory("c", steps=51)
    assert (c.num_tracks, c.num_steps, c.ego_index) == (3, 51, 0)
    assert c.duration_s == pytest.approx(5.0)
    assert [m.element_id for m in c.map_of_kind("lane_center")] == ["lane0", "lane1"] and c.map_of_kind("crosswalk") == []
    assert c.route.element_id == "route"
    no_route = dataclasses.replace(c, map=c.map[:5])
    assert no_route.route is None and no_route.signals == ()
    with pytest.raises(ValueError, match="ego track 'nobody' not found once"):
        dataclasses.replace(c, ego_track_id="nobody").ego_index  # noqa: B018
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.dt = 0.2
