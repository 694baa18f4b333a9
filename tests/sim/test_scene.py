"""Scene packing: drivable lookups, route projection and route points with known answers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rad2cli.sim.scene import pack_scenes


@pytest.fixture
def scene(clip_factory):
    a = clip_factory("a")  # road y in [-1.75, 5.25], route along y = 0 from x = 0
    b = clip_factory("b")
    # clip b: the same road shifted 100 m up in y, without drivable polygons (lanes buffered instead)
    b = replace(b, y=b.y + 100.0, map=tuple(replace(m, ys=m.ys + 100.0) for m in b.map if m.kind != "drivable_area"))
    return pack_scenes([a, b])


def test_on_drivable_across_clips(scene):
    s = np.array([0, 0, 0, 1, 1, 1])
    xy = np.array([[50, 0], [50, 5.0], [50, 7.0], [50, 100.0], [50, 103.5], [50, 106.5]])
    # clip a: polygon up to 5.25; clip b: lane centres at 0 and 3.5 buffered by 1.9 m
    assert scene.on_drivable(s, xy).tolist() == [True, True, False, True, True, False]
    assert not scene.on_drivable(np.array([0]), np.array([[1e5, 1e5]]))[0]  # far outside the raster


def test_a_path_is_drivable_when_every_point_is_unless_the_ego_is_off_the_road_already(scene):
    """Clip a's road spans y in [-1.75, 5.25]: a path along y = 0 stays on it, one drifting
    to y = −4 leaves it at its last points; from an ego at y = 8 (off the road) neither is
    vetoed, so a veto never rules out every candidate."""
    x = np.linspace(12.0, 40.0, 8)
    paths = np.stack([np.stack([x, np.zeros(8)], -1), np.stack([x, np.linspace(0.0, -4.0, 8)], -1)])[None]
    assert scene.paths_on_drivable(np.array([0]), np.array([[10.0, 0.0]]), paths).tolist() == [[True, False]]
    assert scene.paths_on_drivable(np.array([0]), np.array([[10.0, 8.0]]), paths).tolist() == [[True, True]]


def test_route_projection_and_points(scene):
    arc, lat = scene.route_projection(np.array([0, 1]), np.array([[12.0, 1.5], [30.0, 98.0]]))
    np.testing.assert_allclose(arc, [12.0, 30.0], atol=1e-9)
    np.testing.assert_allclose(lat, [1.5, -2.0], atol=1e-9)
    pts, head = scene.route_points(np.array([0]), np.array([[0.0, 10.0, 400.0]]))
    np.testing.assert_allclose(pts[0], [[0, 0], [10, 0], [400, 0]], atol=1e-9)  # beyond the end: straight on
    np.testing.assert_allclose(head, 0.0, atol=1e-12)


def test_packed_drivable_lookup_matches_the_raster_pixel_for_pixel(scene):
    """The bit-packed lookup reads exactly the pixels of each clip's raster."""
    rng = np.random.default_rng(0)
    res = scene.config.drivable_resolution_m
    for s in range(scene.num_clips):
        g, origin = scene.drivable(s)
        r, c = rng.integers(0, g.shape[0], 500), rng.integers(0, g.shape[1], 500)
        xy = origin + (np.stack([c, r], -1) + 0.5) * res
        assert scene.on_drivable(np.full(500, s), xy).tolist() == (g[r, c] > 0).tolist()


def test_route_projection_of_several_points_per_scene_equals_one_at_a_time(scene):
    """(B, Q, 2) in one call gives bit for bit what Q calls of (B, 2) give (the environment
    projects the simulated and the logged pose together)."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(-5, 60, (2, 3, 2)) + np.array([[[0, 0]], [[0, 100.0]]])
    arc, lat = scene.route_projection(np.array([0, 1]), xy)
    assert arc.shape == lat.shape == (2, 3)
    for q in range(3):
        a1, l1 = scene.route_projection(np.array([0, 1]), xy[:, q])
        assert np.array_equal(arc[:, q], a1) and np.array_equal(lat[:, q], l1)
    np.testing.assert_allclose(arc[0], xy[0, :, 0].clip(0), atol=1e-9)  # clip a's route runs along +x from 0
