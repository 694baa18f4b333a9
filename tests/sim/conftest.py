"""Hand-built clips for the BEV, warp and observation tests (a straight 3-lane road), and
synthetic clips with map-sized polygons for the raster tests."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.data.clip import Clip, MapElement
from rad2cli.sim.scene import pack_scenes

DT = 0.1
LANES_Y = (-3.5, 0.0, 3.5)


def road_clip(clip_id: str = "road", steps: int = 60, drivable_polygon: bool = True) -> Clip:
    """Road along +x (lane centres y = -3.5, 0, 3.5; boundaries ±1.75; edges ±5.25).

    Tracks: ego (y=0, 10 m/s from x=0), lead (25 m ahead, 8 m/s), left-lane car (12 m/s),
    a car merging from the right lane at 0.15 rad, a parked static car, a pedestrian
    crossing from the left (valid from step 5) and a cyclist at y=6.5.
    """
    t = np.arange(steps) * DT
    one = np.ones(steps)

    tracks = {  # id: (kind, x, y, yaw, vx, vy, length, width)
        "ego": ("vehicle", 10.0 * t, 0 * t, 0 * t, 10.0 * one, 0 * t, 4.6, 1.9),
        "lead": ("vehicle", 25.0 + 8.0 * t, 0 * t, 0 * t, 8.0 * one, 0 * t, 4.5, 1.8),
        "left": ("vehicle", 5.0 + 12.0 * t, 3.5 * one, 0 * t, 12.0 * one, 0 * t, 4.8, 2.0),
        "merge": ("vehicle", -8.0 + 10.0 * t, -3.5 + 1.5 * t, np.arctan2(1.5, 10.0) * one, 10.0 * one,
                  1.5 * one, 4.5, 1.9),
        "parked": ("static", 45.0 * one, -6.8 * one, 0.05 * one, 0 * t, 0 * t, 4.4, 1.8),
        "ped": ("pedestrian", 32.0 * one, 7.0 - 1.2 * t, -np.pi / 2 * one, 0 * t, -1.2 * one, 0.6, 0.6),
        "bike": ("cyclist", 12.0 + 5.0 * t, 6.5 * one, 0 * t, 5.0 * one, 0 * t, 1.8, 0.7),
    }
    ids = list(tracks)
    arr = lambda i: np.stack([np.broadcast_to(np.asarray(tracks[k][i], float), (steps,)) for k in ids])  # noqa: E731
    valid = np.ones((len(ids), steps), bool)
    valid[ids.index("ped"), :5] = False
    xs = np.linspace(-60.0, 300.0, 73)
    flat = np.zeros_like(xs)
    elems = [MapElement(f"lane{i}", "lane_center", xs, flat + y) for i, y in enumerate(LANES_Y)]
    elems += [MapElement(f"b{i}", "lane_boundary", xs, flat + y) for i, y in enumerate((-1.75, 1.75))]
    elems += [MapElement(f"e{i}", "road_edge", xs, flat + y) for i, y in enumerate((-5.25, 5.25))]
    elems += [MapElement("cw", "crosswalk", np.array([30.0, 30.0]), np.array([-5.25, 5.25]))]
    elems += [MapElement("route", "route", xs[5:], flat[5:])]
    if drivable_polygon:
        elems += [MapElement("road", "drivable_area", np.array([-60.0, 300.0, 300.0, -60.0]),
                             np.array([-5.25, -5.25, 5.25, 5.25]))]
    return Clip(
        clip_id=clip_id, source="test", scenario="unknown", dt=DT, ego_track_id="ego",
        track_ids=np.array(ids, dtype=object), kinds=np.array([tracks[k][0] for k in ids], dtype=object),
        x=arr(1), y=arr(2), yaw=arr(3), vx=arr(4), vy=arr(5),
        length=np.stack([np.full(steps, tracks[k][6]) for k in ids]),
        width=np.stack([np.full(steps, tracks[k][7]) for k in ids]),
        valid=valid, map=tuple(elems),
    )


@pytest.fixture(scope="session")
def road_scene():
    """SceneBatch of two clips: the road with a drivable polygon, and without (lane buffers)."""
    return pack_scenes([road_clip("road"), road_clip("road_nopoly", steps=40, drivable_polygon=False)])


@pytest.fixture(scope="module")
def town():
    """Synthetic clips with map-sized drivable polygons (hundreds of vertices, most far off
    the view) and lane lines leaving and re-entering it."""
    from rad2cli.data.sources.synthetic import generate

    return pack_scenes(list(generate(3, 11)))
