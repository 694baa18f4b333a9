"""Traffic signals in the scene view: each signal's stop line, coloured by its state at
every step (``<root>/signals`` on ``sim_time``, one LineStrips2D row per step holding a
strip per signal; red, yellow, green, grey for unknown).

A stop line crosses the controlled lane at the stop point, ``HALF_WIDTH_M`` each side;
where the map lacks the lane, it crosses the logged ego's heading at the ego's nearest
point to it. Numpy and the data layer only: the viewer never imports the simulator.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rad2cli.data.clip import SIGNAL_CLASS_OF_STATE
from rad2cli.data.signals import lane_heading

if TYPE_CHECKING:
    from rad2cli.data.clip import Clip
    from rad2cli.sim.trace import RolloutTrace

HALF_WIDTH_M = 1.9
"""A stop line reaches this far each side of its stop point (m), as the simulator's rule."""
CLASS_COLORS = np.array([(150, 150, 150), (235, 40, 40), (250, 200, 0), (40, 200, 80)], np.uint8)
"""Colour per signal class (unknown, stop, caution, go)."""


def stop_lines(clip: "Clip | RolloutTrace", ego_xy: np.ndarray, ego_yaw: np.ndarray) -> np.ndarray:
    """(K, 2, 2) float32 stop-line end points (world m) of the clip's K signals; ``ego_xy``
    (T, 2) and ``ego_yaw`` (T,) the logged ego, for signals whose lane the map lacks.
    ``clip``: anything with the clip's ``map`` and ``signals`` (a rollout trace too)."""
    out = np.zeros((len(clip.signals), 2, 2), np.float32)
    for k, sig in enumerate(clip.signals):
        h = lane_heading(clip, sig)
        if not np.isfinite(h):
            ok = np.isfinite(ego_xy).all(-1)
            d = np.where(ok, np.hypot(ego_xy[:, 0] - sig.stop_x, ego_xy[:, 1] - sig.stop_y), np.inf)
            h = float(ego_yaw[int(np.argmin(d))]) if ok.any() else 0.0
        n = np.array([-np.sin(h), np.cos(h)])
        p = np.array([sig.stop_x, sig.stop_y])
        out[k] = [p - HALF_WIDTH_M * n, p + HALF_WIDTH_M * n]
    return out


def state_colors(clip: "Clip | RolloutTrace", num_steps: int) -> np.ndarray:
    """(T, K, 3) uint8 colour of each signal at each of the first ``num_steps`` steps."""
    cls = np.asarray(SIGNAL_CLASS_OF_STATE)[np.stack([s.state[:num_steps] for s in clip.signals], 1)]
    return CLASS_COLORS[cls]


def log_signals(stream, root: str, clip: "Clip | RolloutTrace", times: np.ndarray, ego_xy: np.ndarray, ego_yaw: np.ndarray) -> None:
    """Stop lines of ``clip``'s signals at ``<root>/signals``, one row per time of ``times``
    (T,) (steps 0..T−1), coloured by state; nothing for a clip without signals."""
    if not clip.signals:
        return
    import rerun as rr

    T, K = len(times), len(clip.signals)
    lines = stop_lines(clip, ego_xy, ego_yaw)
    path = f"{root}/signals"
    stream.log(path, rr.LineStrips2D.from_fields(radii=rr.components.Radius.ui_points(3.0), draw_order=12.0),
               static=True)
    cols = rr.LineStrips2D.columns(strips=np.tile(lines, (T, 1, 1)), colors=state_colors(clip, T).reshape(-1, 3),
                                   labels=[s.signal_id for s in clip.signals] * T
                                   ).partition(np.full(T, K, np.int64))
    stream.send_columns(path, indexes=[rr.TimeColumn("sim_time", duration=times)], columns=cols)
