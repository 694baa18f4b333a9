"""The BEV facade (``rad2cli.sim.bev`` re-exports) and the raster content it serves: map,
route, agents and velocities at known pixels, and the fast rasteriser against direct drawing."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.sim import bev
from rad2cli.sim.bev import decode, rasterize, rasterize_steps
from rad2cli.sim.types import BEV_CHANNELS, BEVConfig
from raster_cases import reference_raster

CFG = BEVConfig()
CH = {c: i for i, c in enumerate(BEV_CHANNELS)}


def pixel(x: float, y: float, cfg: BEVConfig = CFG) -> tuple[int, int]:
    """(row, col) of ego-frame (x, y)."""
    return int(round(cfg.ego_row_px - x / cfg.resolution_m)), int(round(cfg.ego_col_px - y / cfg.resolution_m))


def test_facade_re_exports_the_concept_modules_objects():
    from rad2cli.sim import bev_codec, bev_providers, raster

    for mod, names in ((bev_codec, ("decode", "encode", "storage_zero", "to_planar", "to_chw", "is_planar")),
                       (bev_providers, ("ReferenceBEV", "RasterProvider", "PrecomputedProvider", "save_precomputed")),
                       (raster, ("rasterize", "rasterize_steps", "RasterStyle"))):
        for n in names:
            assert getattr(bev, n) is getattr(mod, n), n
    assert bev.META_FILE == "bev.json" and bev.VEL_ZERO == 128 and bev.PLANE == 4


def test_raster_content(road_scene):
    step = 20
    pose = road_scene.ego_log[0, step]  # x = 20 m, y = 0, yaw 0
    bev = decode(rasterize(road_scene, 0, step, pose, CFG))
    assert bev.shape == (8, 128, 128) and bev.dtype == np.float32
    # Road spans y in [-5.25, 5.25]: drivable at the ego, not at y = 10 m.
    assert bev[CH["drivable"]][pixel(5, 0)] == 1.0 and bev[CH["drivable"]][pixel(5, 10)] == 0.0
    # Lane centre at y = 3.5, boundary at y = 1.75, edge at y = -5.25; route along y = 0.
    assert bev[CH["lane_center"]][pixel(10, 3.5)] > 0.9 and bev[CH["lane_center"]][pixel(10, 1.75)] == 0
    assert bev[CH["lane_boundary"]][pixel(10, 1.75)] > 0.9 and bev[CH["lane_boundary"]][pixel(10, -5.25)] > 0.9
    assert bev[CH["route"]][pixel(10, 0)] > 0.9 and bev[CH["route"]][pixel(10, 3.5)] == 0
    # Lead: 25 + 8·2 = 41 m → 21 m ahead at 8 m/s; ego-relative velocity is absolute velocity in the ego frame.
    r, c = pixel(21, 0)
    assert bev[CH["vehicle"], r, c] == 1.0 and bev[CH["pedestrian_cyclist"], r, c] == 0
    assert bev[CH["agent_vx"], r, c] == 8.0 and bev[CH["agent_vy"], r, c] == 0.0
    # Pedestrian at (32, 7 - 2.4) → (12, 4.6), walking -y at 1.2 m/s (quantised to 0.25).
    r, c = pixel(12, 4.6)
    assert bev[CH["pedestrian_cyclist"], r, c] == 1.0 and bev[CH["vehicle"], r, c] == 0
    assert bev[CH["agent_vy"], r, c] == pytest.approx(-1.25)
    # Parked (static) car is a vehicle; no agent at 30 m left.
    assert bev[CH["vehicle"]][pixel(25, -6.8)] == 1.0
    assert bev[CH["vehicle"]][pixel(0, 30)] == 0 and bev[CH["agent_vx"]][pixel(0, 30)] == 0
    # Nothing drawn behind the view's bottom edge wraps around.
    assert bev[CH["vehicle"]].sum() > 0


def test_raster_rotated_pose_rotates_velocity(road_scene):
    step = 20
    pose = road_scene.ego_log[0, step].copy()
    pose[2] = np.pi / 2  # ego facing +y: the lead (world +x at 8 m/s) is to the right, moving -y in ego frame
    bev = decode(rasterize(road_scene, 0, step, pose, CFG))
    r, c = pixel(0, -21)
    assert bev[CH["vehicle"], r, c] == 1.0
    assert bev[CH["agent_vx"], r, c] == 0.0 and bev[CH["agent_vy"], r, c] == -8.0


def test_drivable_without_polygons_buffers_lanes(road_scene):
    pose = road_scene.ego_log[1, 10]
    bev = decode(rasterize(road_scene, 1, 10, pose, CFG))
    d = bev[CH["drivable"]]
    assert d[pixel(5, 0)] == 1.0 and d[pixel(5, 5.0)] > 0.5  # outer lane centre 3.5 + 1.5
    assert d[pixel(5, 7.5)] == 0.0


def test_fast_raster_matches_direct_drawing(road_scene):
    from rad2cli.sim.types import AGENT_KINDS

    assert AGENT_KINDS.index("vehicle") == 0 and AGENT_KINDS.index("static") == 3  # as reference_raster assumes
    rng = np.random.default_rng(0)
    for s, T in ((0, 60), (1, 40)):
        steps = np.array([0, 7, T - 1, 20])
        poses = road_scene.ego_log[s, steps].copy()
        poses[1] += [3.0, -2.0, 0.7]  # turned: lines leave and re-enter the view, partial boxes
        poses[3] += [rng.uniform(-1, 1), rng.uniform(-1, 1), np.pi]  # facing backwards
        fast = rasterize_steps(road_scene, s, steps, poses, CFG)
        for k in range(len(steps)):
            np.testing.assert_array_equal(fast[k], reference_raster(road_scene, s, steps[k], poses[k]))
        # split across threads (4+ steps a thread): the same pixels
        many, many_poses = np.tile(steps, 2), np.tile(poses, (2, 1))
        np.testing.assert_array_equal(rasterize_steps(road_scene, s, many, many_poses, CFG, threads=2),
                                      np.concatenate([fast, fast]))
