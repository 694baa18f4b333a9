"""Raster test cases shared by test_bev.py, test_raster.py and test_raster_draw.py: the
direct way of drawing a raster (what the fast rasteriser must reproduce pixel for pixel)
and random samples of a scene."""

from __future__ import annotations

import math

import cv2
import numpy as np

from rad2cli.geometry import box_corners
from rad2cli.sim.raster import RasterStyle
from rad2cli.sim.types import BEVConfig


def reference_raster(scene, s, t, pose, cfg=BEVConfig(), style=RasterStyle()):
    """The direct way (every polyline of the clip on the 4x canvas in 255, one INTER_AREA
    box filter, one fillPoly per agent and velocity channel): what rasterize_steps' culling,
    2x2 halvings and velocity index image must reproduce pixel for pixel."""
    F, res = style.supersample, cfg.resolution_m

    def px(pts, f):
        c, sn = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = pts[..., 0] - pose[0], pts[..., 1] - pose[1]
        lx, ly = c * dx + sn * dy, -sn * dx + c * dy
        p = np.stack([cfg.ego_col_px - ly / res, cfg.ego_row_px - lx / res], -1)
        return np.rint((p if f == 1 else (p + 0.5) * f - 0.5) * 16).astype(np.int32)

    clip = scene.clips[s]
    pl = lambda kinds, n: [np.stack([m.xs, m.ys], -1) for m in clip.map if m.kind in kinds and len(m.xs) >= n]  # noqa: E731
    H, W = cfg.height_px, cfg.width_px
    out = np.zeros((8, H, W), np.uint8)
    out[6:] = 128
    fine = np.zeros((6, H * F, W * F), np.uint8)
    polys, centres = pl(("drivable_area",), 3), pl(("lane_center",), 2)
    if polys:
        cv2.fillPoly(fine[0], [px(p, F) for p in polys], 255, cv2.LINE_8, 4)
    else:
        cv2.polylines(fine[0], [px(p, F) for p in centres], False, 255,
                      int(round(2 * style.lane_half_width_m / res * F)), cv2.LINE_8, 4)
    route = [scene.route[s, :int(scene.route_len[s])]]
    for ch, lst in ((1, centres), (2, pl(("lane_boundary", "road_edge"), 2)), (3, route)):
        cv2.polylines(fine[ch], [px(p, F) for p in lst], False, 255, 3 * F, cv2.LINE_8, 4)
    ap = scene.agent_pose[s, :, t]
    for j in np.flatnonzero(scene.agent_valid[s, :, t]):
        size = np.maximum(scene.agent_size[s, j], style.min_agent_size_m)
        ch = 4 if scene.agent_kind[s, j] in (0, 3) else 5  # vehicle, static | pedestrian, cyclist
        box = box_corners(ap[j, 0], ap[j, 1], ap[j, 2], size[0] - res / F, size[1] - res / F)
        cv2.fillPoly(fine[ch], [px(box, F)], 255, cv2.LINE_8, 4)
        hard = box_corners(ap[j, 0], ap[j, 1], ap[j, 2], size[0] - res, size[1] - res)
        c, sn = math.cos(pose[2]), math.sin(pose[2])
        v = scene.agent_vel[s, j, t]
        for d, val in enumerate((c * v[0] + sn * v[1], -sn * v[0] + c * v[1])):
            cv2.fillPoly(out[6 + d], [px(hard, 1)], int(np.clip(np.rint(128 + 4 * val), 0, 255)), cv2.LINE_8, 4)
    for ch in range(6):
        cv2.resize(fine[ch], (W, H), dst=out[ch], interpolation=cv2.INTER_AREA)
    return out


def random_samples(scene, rng, B):
    """B random samples (clip, step, pose) of ``scene``: every other pose off the lane and
    turned, every fifth facing backwards."""
    s = rng.integers(0, scene.num_clips, B)
    t = rng.integers(0, scene.num_steps[s])
    poses = scene.ego_log[s, t].copy()
    poses[::2] += rng.normal(0, [6.0, 6.0, 1.0], (len(poses[::2]), 3))  # off the lane, turned
    poses[1::5, 2] += np.pi  # facing backwards
    return s, t, poses
