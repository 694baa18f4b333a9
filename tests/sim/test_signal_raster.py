"""The optional ``signal_stop`` BEV channel: red stop lines land where the line is, and the
default channels are untouched by it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rad2cli.data.clip import SIGNAL_STATES, TrafficSignal
from rad2cli.sim.raster import rasterize
from rad2cli.sim.scene import pack_scenes
from rad2cli.sim.types import BEV_CHANNELS, BEVConfig

RED, GREEN = SIGNAL_STATES.index("stop"), SIGNAL_STATES.index("go")
WITH_SIGNALS = BEVConfig(channels=BEV_CHANNELS + ("signal_stop",))


@pytest.fixture
def lit_scene(clip_factory):
    c = clip_factory("lit", steps=81, lead_gap=300.0)
    states = np.array([RED] * 10 + [GREEN] * 71, np.int8)  # red for the first second
    return pack_scenes([replace(c, signals=(TrafficSignal("s", "lane0", 20.0, 0.0, states),))])


def test_red_stop_line_pixels(lit_scene):
    bev = rasterize(lit_scene, 0, 0, np.array([0.0, 0.0, 0.0]), WITH_SIGNALS)
    ch = bev[WITH_SIGNALS.channels.index("signal_stop")]
    # the line x = 20 m ahead is row 96 - 20 / 0.5 = 56; it spans y = ±1.9 m: columns 64 ∓ 3.8
    rows, cols = np.nonzero(ch > 127)
    assert set(rows.tolist()) <= {55, 56, 57} and 56 in rows
    assert cols.min() >= 59 and cols.max() <= 69 and {61, 64, 67} <= set(cols.tolist())
    assert ch[56, 64] == 255 and ch[50, 64] == 0 and ch[56, 50] == 0
    # seen from (10, 0) looking along +y, the line lies 10 m to the right (ego y = -10), across the view
    turned = rasterize(lit_scene, 0, 5, np.array([10.0, 0.0, np.pi / 2]), WITH_SIGNALS)
    r2, c2 = np.nonzero(turned[WITH_SIGNALS.channels.index("signal_stop")] > 127)
    assert set(c2.tolist()) <= {83, 84, 85} and r2.min() >= 91 and r2.max() <= 101  # y = -10 m: col 84; x = ±1.9


def test_green_draws_nothing_and_defaults_are_unchanged(lit_scene):
    pose = np.array([0.0, 0.0, 0.0])
    green = rasterize(lit_scene, 0, 15, pose, WITH_SIGNALS)
    assert not green[WITH_SIGNALS.channels.index("signal_stop")].any()
    for step in (0, 15):
        default = rasterize(lit_scene, 0, step, pose)  # BEV_CHANNELS only
        ext = rasterize(lit_scene, 0, step, pose, WITH_SIGNALS)
        assert default.shape[0] == len(BEV_CHANNELS) and np.array_equal(ext[:len(BEV_CHANNELS)], default)


def test_unknown_channel_still_refused(lit_scene):
    with pytest.raises(ValueError, match="unknown"):
        rasterize(lit_scene, 0, 0, np.zeros(3), BEVConfig(channels=("drivable", "traffic_cones")))
