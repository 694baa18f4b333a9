"""The semantic BEV raster of a clip step: map, route and agents drawn around a pose.

Raster geometry is :class:`~rad2cli.sim.types.BEVConfig`: pixel (row r, col c) is at
ego-frame x = (ego_row_px - r) * res, y = (ego_col_px - c) * res (up is forward, left
is +y). Integer pixel coordinates are pixel *centres* (OpenCV's convention), so drawing
and :func:`rad2cli.sim.warp.warp` agree to sub-pixel accuracy. Values are the uint8
storage of :mod:`rad2cli.sim.bev_codec`:

- occupancy: 0..255 area coverage, drawn on a canvas ``supersample`` times finer and
  box-filtered (:class:`RasterStyle`). Vehicles are kinds vehicle and static;
  pedestrians and cyclists share a channel; lane boundaries include road edges;
  crosswalks are not drawn.
- velocity: painted with hard edges inside each agent's box, so the value is exact there.
- ``signal_stop`` (optional, :data:`~rad2cli.sim.types.OPTIONAL_BEV_CHANNELS`): the stop
  lines of the signals red at the step, drawn like a map line.

How it is fast (same pixels as drawing every polyline of the clip and box-filtering the
whole canvas, which it replaced; ``tests/sim/test_bev.py`` and ``tests/sim/test_raster.py``
compare them):

- :func:`rasterize_samples` draws samples of any clips in one call (one fine canvas, the
  coordinate maths of all samples done at once), so a training batch of one step from
  each of 64 clips costs about what 64 steps of one clip do;
- lines are cut into chunks of 8 segments with bounding circles, and chunks beyond the
  view (by more than any line's half width) are skipped before any transform; of the
  rest, segments wholly beyond one edge of the canvas (by more than the line's half
  width) are dropped, since OpenCV draws a thick polyline as the union of per-segment
  quads and per-vertex discs;
- polygons (drivable area) lose the vertices whose two edges both lie above the canvas
  (or both below), which change no pixel of OpenCV's scanline fill
  (:func:`~rad2cli.sim.raster_canvas.fill_vertices`): most of a map-sized polygon, and OpenCV's walk over the rows
  up to them;
- the fine canvas is drawn with value 64 and halved by 2×2 ``INTER_AREA`` steps (OpenCV's
  vectorised case; a 4×4 area filter is ~7× slower): the averages stay exact integers,
  and one exact scaling maps them to the coverage code ``round(255 · n / F²)``;
- one fine canvas is drawn, filtered and cleared a channel at a time (it stays in the
  cache), over only the rows the channel drew on; agents' velocities are drawn as one
  agent-index image and looked up per channel;
- samples of a call can be split across the shared thread pool (``threads``).

Modules: this one is the entry points; :mod:`~rad2cli.sim.raster_map` prepares a clip's
map once (and holds :class:`RasterStyle`), :mod:`~rad2cli.sim.raster_canvas` the
fixed-point canvas and its reduction, :mod:`~rad2cli.sim.raster_draw` the drawing job.
"""

from __future__ import annotations

import numpy as np

from rad2cli.sim.bev_codec import VEL_ZERO, VELOCITY_CHANNELS, channel_index
from rad2cli.sim.parallel import parallel_range
from rad2cli.sim.raster_draw import RasterJob
from rad2cli.sim.raster_map import ClipMap, RasterStyle, prepare_clip
from rad2cli.sim.scene import SceneBatch
from rad2cli.sim.types import KNOWN_BEV_CHANNELS, BEVConfig

__all__ = ["ClipMap", "RasterStyle", "prepare_clip", "rasterize", "rasterize_samples", "rasterize_steps"]


def rasterize_steps(scene: SceneBatch, scene_idx: int, steps: np.ndarray, poses: np.ndarray,
                    cfg: BEVConfig = BEVConfig(), style: RasterStyle = RasterStyle(),
                    threads: int = 1, prepared: ClipMap | None = None) -> np.ndarray:
    """Rasterise clip ``scene_idx`` at steps (B,) around world poses (B, 3): (B, C, H, W) uint8.

    Map and route are drawn from the clip's polylines, agents (logged, valid at the step)
    as oriented boxes; velocities are rotated into each pose's frame. Encoding:
    :mod:`rad2cli.sim.bev_codec`. Steps are clamped to the clip. Unknown channel names
    raise ValueError. ``threads`` > 1 splits the steps across the shared thread pool.
    ``prepared``: :func:`prepare_clip` of this clip with the same cfg and style.
    """
    steps = np.atleast_1d(np.asarray(steps, np.int64))
    s = int(scene_idx)
    return rasterize_samples(scene, np.full(len(steps), s), steps, poses, cfg, style, threads,
                             None if prepared is None else {s: prepared})


def rasterize_samples(scene: SceneBatch, scene_idx: np.ndarray, steps: np.ndarray, poses: np.ndarray,
                      cfg: BEVConfig = BEVConfig(), style: RasterStyle = RasterStyle(), threads: int = 1,
                      prepared: dict | None = None) -> np.ndarray:
    """Rasterise samples of any clips, clip ``scene_idx`` (B,) at ``steps`` (B,) around world
    poses (B, 3): (B, C, H, W) uint8, each exactly as :func:`rasterize_steps` draws it.

    All samples share one fine canvas and their coordinate maths is done at once, so a
    batch of one step from each of many clips costs about what as many steps of one clip
    do. ``prepared``: a dict clip index -> :func:`prepare_clip` of that clip with the same
    cfg and style, read and filled (reuse it across calls). ``threads`` > 1 splits the
    samples across the shared thread pool.
    """
    steps = np.atleast_1d(np.asarray(steps, np.int64))
    scene_idx = np.broadcast_to(np.asarray(scene_idx, np.int64), steps.shape)
    poses = np.asarray(poses, np.float64).reshape(-1, 3)
    channels = tuple(cfg.channels)
    unknown = [c for c in channels if c not in KNOWN_BEV_CHANNELS]
    if unknown:
        raise ValueError(f"raster channels {unknown} unknown; known: {KNOWN_BEV_CHANNELS}")
    ci = channel_index(channels)
    B, C, H, W = len(steps), len(channels), cfg.height_px, cfg.width_px
    out = np.zeros((B, C, H, W), np.uint8)
    for c in VELOCITY_CHANNELS:
        if c in ci:
            out[:, ci[c]] = VEL_ZERO
    if B == 0:
        return out
    prepared = {} if prepared is None else prepared
    for s in np.unique(scene_idx).tolist():
        if s not in prepared:
            prepared[s] = prepare_clip(scene, s, cfg, style)
    ts = np.clip(steps, 0, scene.num_steps[scene_idx] - 1)
    order = np.argsort(scene_idx, kind="stable")  # a thread's samples: few clips
    job = RasterJob(scene, cfg, style, prepared, ci, order, scene_idx, ts, poses, out)
    parallel_range(job, B, threads, min_per_thread=4)
    return out


def rasterize(scene: SceneBatch, scene_idx: int, step: int, pose: np.ndarray,
              cfg: BEVConfig = BEVConfig(), style: RasterStyle = RasterStyle()) -> np.ndarray:
    """One clip step around a world pose (3,): (C, H, W) uint8 (see :func:`rasterize_steps`)."""
    return rasterize_steps(scene, scene_idx, np.array([step]), np.asarray(pose)[None], cfg, style)[0]
