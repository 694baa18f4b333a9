"""Per-clip summaries of a dataset (for ``rad2 datasets show --clips``)."""

from __future__ import annotations

import numpy as np

from rad2cli.data.clip import Clip


def clip_summary(c: Clip) -> dict:
    e = c.ego_index
    v = c.valid[e]
    x, y = c.x[e][v], c.y[e][v]
    dist = float(np.hypot(np.diff(x), np.diff(y)).sum()) if len(x) > 1 else 0.0
    speed = np.hypot(c.vx[e][v], c.vy[e][v])
    return {
        "clip_id": c.clip_id, "scenario": c.scenario, "duration_s": c.duration_s, "tracks": c.num_tracks,
        "map_elements": len(c.map), "ego_distance_m": dist, "ego_max_speed_mps": float(speed.max()) if len(speed) else 0.0,
    }


def clip_summaries(ds) -> list[dict]:
    return [clip_summary(c) for c in ds]
