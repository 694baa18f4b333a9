"""Log dataset clips and simulated rollouts: map, boxes, candidates, BEV images, TTC, events.

Everything time-varying goes through ``send_columns`` on the ``sim_time`` timeline
(seconds = step · dt): one LineStrips2D row per kind per step, not one entity per agent,
which keeps recordings small and logging ~100x faster than row-by-row ``log`` calls.
Styling (colour, radius, draw order) is logged once as static and joined by the viewer.

World views: Rerun's 2-D views draw +y downwards, so each scene root gets a static
``Transform3D(scale=(1, -1, 1))``; the stored coordinates stay world metres, and the
map shows north up with counter-clockwise yaw. The BEV images live in their own 2-D
views in pixel space (``bev/...``); overlays there (ego box, candidates) are converted
with the :class:`BEVConfig` geometry, pixel centres at +0.5.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rad2cli.viz.recording import Recorder, SceneTab
from rad2cli.viz.signals import log_signals

if TYPE_CHECKING:  # the simulator's modules import torch; the viewer must not
    from rad2cli.data.clip import Clip, MapElement
    from rad2cli.sim.trace import RolloutTrace
    from rad2cli.sim.types import BEVConfig

TIMELINE = "sim_time"

KIND_COLORS = {
    "vehicle": (70, 130, 255),
    "pedestrian": (255, 70, 70),
    "cyclist": (255, 170, 30),
    "static": (150, 150, 150),
}
OTHER_KIND_COLOR = (200, 120, 255)
MAP_COLORS = {
    "drivable_area": (95, 95, 95),
    "lane_center": (120, 120, 120),
    "lane_boundary": (215, 215, 215),
    "road_edge": (240, 240, 240),
    "crosswalk": (230, 220, 90),
    "route": (60, 200, 90),
}
MAP_DRAW_ORDER = {"drivable_area": 0.0, "lane_center": 1.0, "lane_boundary": 1.5, "road_edge": 2.0, "crosswalk": 2.5, "route": 3.0}
EGO_COLOR = (255, 215, 0)
EGO_LOG_COLOR = (200, 200, 200, 140)
CHOSEN_COLOR = (255, 0, 200)
BEV_LAYERS = (  # painted in this order, later layers on top
    ("drivable", (70, 70, 70)),
    ("lane_boundary", (190, 190, 190)),
    ("lane_center", (255, 255, 255)),
    ("route", (40, 200, 70)),
    ("vehicle", (60, 110, 255)),
    ("pedestrian_cyclist", (255, 50, 50)),
)
EGO_VIEW_BOUNDS = (-30.0, 30.0, -60.0, 20.0)
"""Follow-ego view extent (u0, u1, v0, v1) in metres of the view frame: 30 m either side,
60 m ahead (up on screen) and 20 m behind."""
_VIEW_TO_EGO = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""Follow-ego view frame (u right, v down on screen) → ego frame (x forward, y left): x = -v, y = -u."""
_VIRIDIS = np.array([(68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37)], dtype=np.float64)
_WARN_WORDS = ("collision", "collide", "off-road", "offroad", "off_road", "off road")


# -- geometry helpers ---------------------------------------------------------------------
def box_polygons(x, y, yaw, length, width) -> np.ndarray:
    """Closed box outlines with a pointed nose (shows heading). Inputs broadcast to S;
    returns (*S, 6, 2) float32 world points, first point repeated last."""
    x, y, yaw, length, width = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, yaw, length, width)))
    hl, hw = length[..., None] / 2, width[..., None] / 2
    # rear-left, front-left shoulder, nose, front-right shoulder, rear-right, rear-left
    fx = np.array([-1.0, 0.6, 1.0, 0.6, -1.0, -1.0])
    fy = np.array([1.0, 1.0, 0.0, -1.0, -1.0, 1.0])
    lx, ly = fx * hl, fy * hw
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    pts = np.stack([x[..., None] + c * lx - s * ly, y[..., None] + s * lx + c * ly], axis=-1)
    return pts.astype(np.float32)


def to_ego(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World (..., 2) points into the frame of ``pose`` (x, y, yaw); ``pose`` must
    broadcast to ``points.shape[:-1] + (3,)``. Returns (..., 2) float64."""
    d = points - pose[..., :2]
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def ego_view_transforms(ego_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-step transform of the follow-ego view frame into the world (its parent).

    ``ego_pose`` (T, 3) world (x, y, yaw). Returns (translation (T, 3), matrix (T, 3, 3))
    with ``world = R(yaw) · V · p + (x, y, 0)`` for a view point ``p = (u, v, 0)``, ``V`` =
    :data:`_VIEW_TO_EGO`: the ego at the view origin, its heading up on screen and its
    left to the left (a 2-D view draws +v downwards)."""
    pose = np.asarray(ego_pose, dtype=np.float64)
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    rot = np.zeros((len(pose), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    translation = np.concatenate([pose[:, :2], np.zeros((len(pose), 1))], axis=1)
    return translation.astype(np.float32), (rot @ _VIEW_TO_EGO).astype(np.float32)


def _send_ego_view(stream, path: str, times: np.ndarray, ego_pose: np.ndarray) -> None:
    rr = _rr()
    translation, mat = ego_view_transforms(ego_pose)
    stream.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=times)],
                        columns=rr.Transform3D.columns(translation=translation, mat3x3=mat))


def ego_to_pixels(xy: np.ndarray, cfg: "BEVConfig") -> np.ndarray:
    """Ego-frame (..., 2) metres to image-view (u, v) = (col, row) + 0.5 (pixel centres)."""
    u = cfg.ego_col_px - xy[..., 1] / cfg.resolution_m + 0.5
    v = cfg.ego_row_px - xy[..., 0] / cfg.resolution_m + 0.5
    return np.stack([u, v], axis=-1).astype(np.float32)


def score_colors(scores: np.ndarray) -> np.ndarray:
    """Scores (...) → (..., 4) uint8 viridis colours, low = purple, high = yellow.

    Scores in [0, 1] (discriminator probabilities) map absolutely; anything else is
    min-max normalised over the array so colours stay comparable within a rollout."""
    s = np.asarray(scores, dtype=np.float64)
    finite = s[np.isfinite(s)]
    if finite.size and (finite.min() < 0.0 or finite.max() > 1.0):
        lo, hi = finite.min(), finite.max()
        s = (s - lo) / (hi - lo) if hi > lo else np.full_like(s, 0.5)
    s = np.clip(np.nan_to_num(s, nan=0.0), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    i = np.minimum(s.astype(int), len(_VIRIDIS) - 2)
    f = (s - i)[..., None]
    rgb = _VIRIDIS[i] * (1 - f) + _VIRIDIS[i + 1] * f
    return np.concatenate([rgb, np.full(rgb.shape[:-1] + (1,), 255.0)], axis=-1).astype(np.uint8)


def bev_composite(bev: np.ndarray, channels: tuple[str, ...]) -> np.ndarray:
    """(..., C, H, W) raster → (..., H, W, 3) uint8 colour composite.

    Occupancy is ``>= 128`` for uint8 rasters (0/255) and ``>= 0.5`` for float ones.
    Drivable grey, lanes white, route green, vehicles blue, pedestrians/cyclists red;
    velocity channels are not drawn. A raster with none of these channel names (learned
    features) is shown as the grey-scale channel maximum, normalised per image."""
    bev = np.asarray(bev)
    index = {name: i for i, name in enumerate(channels)} if len(channels) == bev.shape[-3] else {}
    layers = [(index[name], rgb) for name, rgb in BEV_LAYERS if name in index]
    if not layers:
        out = np.zeros(bev.shape[:-3] + bev.shape[-2:] + (3,), dtype=np.uint8)
        m = np.abs(bev.astype(np.float32)).max(axis=-3)
        top = m.reshape(m.shape[:-2] + (-1,)).max(axis=-1)[..., None, None]
        g = (255.0 * m / np.where(top > 0, top, 1.0)).astype(np.uint8)
        out[...] = g[..., None]
        return out
    thr = 128 if bev.dtype == np.uint8 else 0.5
    # painter's algorithm as "highest layer index wins", then one palette lookup
    # (~5x faster than assigning RGB through boolean masks; np.take beats fancy indexing)
    idx = np.zeros(bev.shape[:-3] + bev.shape[-2:], dtype=np.uint8)
    for k, (ch, _) in enumerate(layers, start=1):
        np.maximum(idx, (bev[..., ch, :, :] >= thr).view(np.uint8) * np.uint8(k), out=idx)
    palette = np.array([(0, 0, 0)] + [rgb for _, rgb in layers], dtype=np.uint8)
    return np.take(palette, idx, axis=0)


# -- low-level loggers ------------------------------------------------------------------------
def _rr():
    import rerun as rr

    return rr


def _esc(part: object) -> str:
    return _rr().escape_entity_path_part(str(part))


def _ui(points: float):
    return _rr().components.Radius.ui_points(points)


def _style(stream, path: str, color, radius_pt: float, draw_order: float) -> None:
    # Only for entities whose colour is constant: a static component would override
    # any per-step value of the same component.
    rr = _rr()
    stream.log(
        path,
        rr.LineStrips2D.from_fields(colors=[color], radii=_ui(radius_pt), draw_order=draw_order),
        static=True,
    )


def _send_strips(stream, path: str, times: np.ndarray, strips, lengths: np.ndarray, **per_strip) -> None:
    """One row per time; row i holds ``lengths[i]`` of the (flattened, time-major) strips."""
    rr = _rr()
    cols = rr.LineStrips2D.columns(strips=strips, **per_strip).partition(np.asarray(lengths, dtype=np.int64))
    stream.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=times)], columns=cols)


def _flip_y(stream, root: str) -> None:
    rr = _rr()
    stream.log(root, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)


def _bounds(xy: np.ndarray, margin: float = 15.0) -> tuple[float, float, float, float] | None:
    xy = xy[np.isfinite(xy).all(axis=-1)]
    if not len(xy):
        return None
    (x0, y0), (x1, y1) = xy.min(axis=0), xy.max(axis=0)
    return float(x0 - margin), float(x1 + margin), float(y0 - margin), float(y1 + margin)


def _log_map(stream, root: str, elements: "tuple[MapElement, ...]") -> None:
    """Static LineStrips2D per map kind at ``<root>/map/<kind>``; drivable areas closed."""
    rr = _rr()
    by_kind: dict[str, list[np.ndarray]] = {}
    for e in elements:
        pts = np.stack([np.asarray(e.xs, np.float32), np.asarray(e.ys, np.float32)], axis=-1)
        if len(pts) < 2:
            continue
        if e.kind == "drivable_area":
            pts = np.concatenate([pts, pts[:1]])
        by_kind.setdefault(e.kind, []).append(pts)
    for kind, strips in by_kind.items():
        width = 2.0 if kind in ("route", "road_edge") else 1.0
        stream.log(
            f"{root}/map/{_esc(kind)}",
            rr.LineStrips2D(
                strips,
                colors=[MAP_COLORS.get(kind, (160, 160, 160))],
                radii=_ui(width),
                draw_order=MAP_DRAW_ORDER.get(kind, 2.0),
            ),
            static=True,
        )


def _log_agents(stream, root: str, polys: np.ndarray, valid: np.ndarray, kinds: np.ndarray, times: np.ndarray) -> None:
    """``polys`` (N, T, P, 2), ``valid`` (N, T), ``kinds`` (N,): one entity per kind,
    ``<root>/<kind>``, one row per step (empty rows where no agent of that kind is valid)."""
    kinds = np.asarray(kinds).astype(str)
    for kind in dict.fromkeys(kinds.tolist()):
        sel = kinds == kind
        v = valid[sel].T  # (T, Nk), time-major so the flattened strips follow the rows
        if not v.any():
            continue
        path = f"{root}/{_esc(kind)}"
        _style(stream, path, KIND_COLORS.get(kind, OTHER_KIND_COLOR), 1.5, 10.0)
        _send_strips(stream, path, times, polys[sel].transpose(1, 0, 2, 3)[v], v.sum(axis=1))


def _send_scalars(stream, path: str, times: np.ndarray, values: np.ndarray, name: str, color) -> None:
    rr = _rr()
    stream.log(path, rr.SeriesLines(names=name, colors=[color]), static=True)
    stream.send_columns(
        path,
        indexes=[rr.TimeColumn(TIMELINE, duration=times)],
        columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
    )


def _send_image(stream, path: str, times: np.ndarray, images: np.ndarray) -> None:
    """``images`` (T, H, W, 3) uint8 → one Image row per step (format logged once)."""
    rr = _rr()
    n, h, w, _ = images.shape
    fmt = rr.components.ImageFormat(width=w, height=h, color_model="RGB", channel_datatype="U8")
    stream.log(path, rr.Image.from_fields(format=fmt, draw_order=-10.0), static=True)
    stream.send_columns(
        path,
        indexes=[rr.TimeColumn(TIMELINE, duration=times)],
        columns=rr.Image.columns(buffer=np.ascontiguousarray(images).reshape(n, -1)),
    )


def _send_events(stream, path: str, dt: float, events: list[tuple[int, str]]) -> None:
    rr = _rr()
    if not events:
        return
    steps = np.array([int(s) for s, _ in events], dtype=np.float64)
    texts = [str(t) for _, t in events]
    levels = ["WARN" if any(w in t.lower() for w in _WARN_WORDS) else "INFO" for t in texts]
    stream.send_columns(
        path,
        indexes=[rr.TimeColumn(TIMELINE, duration=steps * dt)],
        columns=rr.TextLog.columns(text=texts, level=levels),
    )


# -- public -------------------------------------------------------------------------------------
def log_clip(rec: Recorder, clip: "Clip", prefix: str = "world") -> None:
    """A dataset clip on ``sim_time``: static map, per-step agent boxes per kind, the ego
    box per step and the logged ego path (static). N tracks, T steps → T rows per kind."""
    s = rec.stream
    times = np.arange(clip.num_steps, dtype=np.float64) * clip.dt
    _flip_y(s, prefix)
    _log_map(s, prefix, clip.map)
    ego = clip.ego_index
    log_signals(s, prefix, clip, times, np.stack([clip.x[ego], clip.y[ego]], -1), clip.yaw[ego])
    polys = box_polygons(clip.x, clip.y, clip.yaw, clip.length, clip.width)  # (N, T, 6, 2)
    valid = np.asarray(clip.valid, dtype=bool)
    others = np.arange(clip.num_tracks) != ego
    _log_agents(s, f"{prefix}/agents", polys[others], valid[others], clip.kinds[others], times)
    ev = valid[ego]
    if ev.any():
        _style(s, f"{prefix}/ego", EGO_COLOR, 2.5, 20.0)
        _send_strips(s, f"{prefix}/ego", times, polys[ego][ev], ev.astype(np.int64))
        path = np.stack([clip.x[ego][ev], clip.y[ego][ev]], axis=-1).astype(np.float32)
        _rr_log_path(s, f"{prefix}/ego_path", path, EGO_LOG_COLOR, 1.0, 5.0)
    ego_xy = np.stack([clip.x[ego][ev], clip.y[ego][ev]], axis=-1)
    rec.add_scene(SceneTab(title=f"clip {clip.clip_id}", world=prefix, bounds=_bounds(ego_xy)))


def _rr_log_path(stream, path: str, pts: np.ndarray, color, radius_pt: float, order: float) -> None:
    rr = _rr()
    stream.log(path, rr.LineStrips2D([pts], colors=[color], radii=_ui(radius_pt), draw_order=order), static=True)


def log_rollout(rec: Recorder, trace: "RolloutTrace", prefix: str | None = None) -> None:
    """A simulated rollout (T steps, N agents, M candidates of Tp waypoints) on ``sim_time``.

    World (``prefix``, default ``sim/<clip>/<rollout>``): map; ``agents/<kind>``, ``ego``
    (simulated box), ``ego_path`` (path so far), ``ego_log`` (logged ego ghost) — T rows
    each; ``ego_view`` (a per-step transform: the frame of the "follow ego" view, see
    :func:`ego_view_transforms`); ``candidates`` (M strips coloured by score, starting at the ego) and ``chosen``
    (thick magenta, labelled with its score) — one row per decision step (``chosen >= 0``),
    so between decisions the viewer keeps showing the latched plan.
    BEV (``bev/<clip>/<rollout>/{reference,warped}``): colour composites placed in metres
    (a static transform: 1 px = resolution_m, the ego at the origin) with overlays: the logged ego and the simulated ego (relative) on the reference, the
    simulated ego and candidates on the warped one (the warp is to the simulated pose).
    Metrics: ``metrics/<clip>/<rollout>/{ttc,progress}``; events: ``events/<clip>/<rollout>``.
    """
    s = rec.stream
    key = f"{_esc(trace.clip_id)}/{_esc(trace.rollout)}"
    prefix = prefix or f"sim/{key}"
    bev_root, metrics_root, events_root = f"bev/{key}", f"metrics/{key}", f"events/{key}"
    ego_pose = np.asarray(trace.ego_pose, dtype=np.float64)
    n_steps = ego_pose.shape[0]
    times = np.arange(n_steps, dtype=np.float64) * trace.dt

    _flip_y(s, prefix)
    _log_map(s, prefix, trace.map)
    log_signals(s, prefix, trace, times, np.asarray(trace.ego_log)[:, :2], np.asarray(trace.ego_log)[:, 2])

    # agents: sizes are per agent (N, 2), broadcast over steps
    pose = np.asarray(trace.agent_pose, dtype=np.float64)
    if pose.size:
        size = np.asarray(trace.agent_size, dtype=np.float64)[:, None, :]
        polys = box_polygons(pose[..., 0], pose[..., 1], pose[..., 2], size[..., 0], size[..., 1])
        _log_agents(s, f"{prefix}/agents", polys, np.asarray(trace.agent_valid, bool), trace.agent_kind, times)

    _log_ego(s, prefix, trace, times)
    cand_px = _log_candidates(s, prefix, trace, times)
    bev_size = _log_bev(s, bev_root, trace, times, cand_px)

    _send_scalars(s, f"{metrics_root}/ttc", times, trace.ttc, "TTC (s)", (255, 120, 0))
    _send_scalars(s, f"{metrics_root}/progress", times, trace.progress, "progress (m)", (60, 200, 90))
    _send_events(s, events_root, trace.dt, list(trace.events))
    cfg = trace.bev_config
    rec.add_scene(
        SceneTab(
            title=f"{trace.clip_id} #{trace.rollout}",
            world=prefix,
            ego_view=f"{prefix}/ego_view",
            ego_view_bounds=EGO_VIEW_BOUNDS,
            bev=bev_root if bev_size else None,
            metrics=metrics_root,
            events=events_root,
            bounds=_bounds(ego_pose[:, :2]),
            bev_size=bev_size,
            bev_metres=None if bev_size is None else (
                -cfg.ego_col_px * cfg.resolution_m, (bev_size[1] - cfg.ego_col_px) * cfg.resolution_m,
                -cfg.ego_row_px * cfg.resolution_m, (bev_size[0] - cfg.ego_row_px) * cfg.resolution_m),
        )
    )


def _log_ego(s, prefix: str, trace: "RolloutTrace", times: np.ndarray) -> None:
    """The simulated ego's box and path so far, the logged ego's ghost and path, and the
    "follow ego" frame, T rows each."""
    ego_pose = np.asarray(trace.ego_pose, dtype=np.float64)
    ego_log = np.asarray(trace.ego_log, dtype=np.float64)
    n_steps = ego_pose.shape[0]
    ones = np.ones(n_steps, dtype=np.int64)
    el, ew = float(trace.ego_size[0]), float(trace.ego_size[1])
    ego_polys = box_polygons(ego_pose[:, 0], ego_pose[:, 1], ego_pose[:, 2], el, ew)  # (T, 6, 2)
    _style(s, f"{prefix}/ego", EGO_COLOR, 2.5, 20.0)
    _send_strips(s, f"{prefix}/ego", times, ego_polys, ones)
    xy = ego_pose[:, :2].astype(np.float32)
    _style(s, f"{prefix}/ego_path", EGO_COLOR, 1.0, 6.0)
    _send_strips(s, f"{prefix}/ego_path", times, [xy[: t + 1] for t in range(n_steps)], ones)
    _style(s, f"{prefix}/ego_log", EGO_LOG_COLOR, 1.5, 8.0)
    _send_strips(s, f"{prefix}/ego_log", times, box_polygons(ego_log[:, 0], ego_log[:, 1], ego_log[:, 2], el, ew), ones)
    _rr_log_path(s, f"{prefix}/ego_log_path", ego_log[:, :2].astype(np.float32), EGO_LOG_COLOR, 1.0, 5.0)
    # a frame that follows the ego (heading up): the origin of the "follow ego" view
    _send_ego_view(s, f"{prefix}/ego_view", times, ego_pose)


def _log_candidates(s, prefix: str, trace: "RolloutTrace", times: np.ndarray):
    """Candidates and the chosen one at the decision steps, prefixed with the ego position
    so they start at the car. Returns (decision steps (D,), strips (D, M, Tp+1, 2), finite
    (D, M), colours, chosen (D,)) for the BEV overlays, or None without decisions."""
    ego_pose = np.asarray(trace.ego_pose, dtype=np.float64)
    chosen = np.asarray(trace.chosen, dtype=np.int64)
    cand = np.asarray(trace.candidates, dtype=np.float64)
    dec = np.flatnonzero(chosen >= 0)
    if not (dec.size and cand.ndim == 4):
        return None
    d_cand = cand[dec]  # (D, M, Tp, 2)
    start = np.broadcast_to(ego_pose[dec, None, None, :2], d_cand.shape[:2] + (1, 2))
    strips = np.concatenate([start, d_cand], axis=2)  # (D, M, Tp+1, 2)
    ok = np.isfinite(strips).all(axis=(2, 3))  # (D, M)
    scores = np.asarray(trace.scores, dtype=np.float64)[dec]
    colors = score_colors(scores)
    s.log(f"{prefix}/candidates", _rr().LineStrips2D.from_fields(radii=_ui(1.0), draw_order=15.0), static=True)
    _send_strips(s, f"{prefix}/candidates", times[dec], strips[ok].astype(np.float32), ok.sum(axis=1), colors=colors[ok])
    pick = chosen[dec]
    labels = [f"score {scores[i, k]:.3f}" for i, k in enumerate(pick)]
    _style(s, f"{prefix}/chosen", CHOSEN_COLOR, 3.0, 16.0)
    _send_strips(s, f"{prefix}/chosen", times[dec], strips[np.arange(dec.size), pick].astype(np.float32),
                 np.ones(dec.size, np.int64), labels=labels)
    return dec, strips, ok, colors, pick


def _log_bev(s, bev_root: str, trace: "RolloutTrace", times: np.ndarray, cand_px) -> tuple[int, int] | None:
    """The reference and warped BEV images, placed in metres, with their overlays (pixel
    space). Returns the images' (H, W), or None when the trace holds none."""
    cfg = trace.bev_config
    bev_size = None
    for name, raster in (("reference", trace.bev_ref), ("warped", trace.bev_warped)):
        if raster is None:
            continue
        bev_size = (int(np.shape(raster)[-2]), int(np.shape(raster)[-1]))
        path = f"{bev_root}/{name}"
        # placed in metres: 1 px = resolution_m, the ego at the origin (columns = -y, rows = -x of the ego frame)
        res = float(cfg.resolution_m)
        s.log(path, _rr().Transform3D(translation=[-cfg.ego_col_px * res, -cfg.ego_row_px * res, 0.0],
                                      scale=[res, res, 1.0]), static=True)
        sel = np.ones(len(times), bool) if trace.bev_mask is None else np.asarray(trace.bev_mask, bool)[: len(times)]
        raster = np.asarray(raster)
        frames = raster if len(raster) == sel.sum() and len(raster) != len(times) else raster[: len(times)][sel]
        _send_image(s, path, times[sel], bev_composite(frames, tuple(cfg.channels)))
        if name == "reference":
            _overlay_reference(s, path, trace, times)
        else:
            _overlay_warped(s, path, trace, times, cand_px)
    return bev_size


def _overlay_reference(s, path: str, trace: "RolloutTrace", times: np.ndarray) -> None:
    """The raster is centred on the logged ego; show where the simulated ego sits in it."""
    cfg = trace.bev_config
    ego_pose = np.asarray(trace.ego_pose, dtype=np.float64)
    ego_log = np.asarray(trace.ego_log, dtype=np.float64)
    el, ew = float(trace.ego_size[0]), float(trace.ego_size[1])
    centre_box = box_polygons(0.0, 0.0, 0.0, el, ew)  # (6, 2) ego frame
    _rr_log_path(s, f"{path}/ego_log", ego_to_pixels(centre_box, cfg), EGO_LOG_COLOR, 1.5, 20.0)
    rel = to_ego(ego_pose[:, :2], ego_log)  # (T, 2)
    rel_yaw = ego_pose[:, 2] - ego_log[:, 2]
    boxes = box_polygons(rel[:, 0], rel[:, 1], rel_yaw, el, ew)
    _style(s, f"{path}/ego", EGO_COLOR, 1.5, 21.0)
    _send_strips(s, f"{path}/ego", times, ego_to_pixels(boxes, cfg), np.ones(ego_pose.shape[0], dtype=np.int64))


def _overlay_warped(s, path: str, trace: "RolloutTrace", times: np.ndarray, cand_px) -> None:
    """The warped raster is centred on the simulated ego: its box and the candidates."""
    cfg = trace.bev_config
    el, ew = float(trace.ego_size[0]), float(trace.ego_size[1])
    centre_box = box_polygons(0.0, 0.0, 0.0, el, ew)  # (6, 2) ego frame
    _rr_log_path(s, f"{path}/ego", ego_to_pixels(centre_box, cfg), EGO_COLOR, 1.5, 21.0)
    if cand_px is None:
        return
    ego_pose = np.asarray(trace.ego_pose, dtype=np.float64)
    dec, strips, ok, colors, pick = cand_px
    local = ego_to_pixels(to_ego(strips, ego_pose[dec][:, None, None, :]), cfg)  # (D, M, Tp+1, 2)
    s.log(f"{path}/candidates", _rr().LineStrips2D.from_fields(radii=_ui(1.0), draw_order=15.0), static=True)
    _send_strips(s, f"{path}/candidates", times[dec], local[ok], ok.sum(axis=1), colors=colors[ok])
    _style(s, f"{path}/chosen", CHOSEN_COLOR, 2.5, 16.0)
    _send_strips(s, f"{path}/chosen", times[dec], local[np.arange(dec.size), pick], np.ones(dec.size, np.int64))
