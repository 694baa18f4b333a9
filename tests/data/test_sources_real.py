"""What every real-log adapter (av2, av2-sensor, womd, scenarionet) promises, on the shared
samples: the clip contract, durations, ego travel and route, vehicles near lanes and longer
than wide, and the one-line errors for a missing or empty path. Each adapter's own tests are
in ``tests/data/sources/test_<adapter>.py``.

The samples are non-commercial data kept outside the repo in ``../shared/data`` (or
``$RAD2_SHARED_DATA``); tests that need them skip when absent. Corrupted copies are
written only into pytest's tmp_path.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from rad2cli.data.clip import MAP_KINDS, TRACK_KINDS, Clip
from rad2cli.data.sources import av2, av2_sensor, scenarionet, womd
from rad2cli.errors import Rad2InputError


def _shared_data() -> Path:
    env = os.environ.get("RAD2_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data"


DATA = _shared_data()
READERS = {"av2": av2.read, "av2-sensor": av2_sensor.read, "womd": womd.read, "scenarionet": scenarionet.read}
SAMPLE_DIR = {"av2": "av2/forecasting", "av2-sensor": "av2/sensor_logs", "womd": "womd", "scenarionet": "scenarionet"}
EXPECTED_CLIPS = {"av2": 1, "av2-sensor": 1, "womd": 1, "scenarionet": 6}
DURATION_S = {"av2": (10.8, 11.0), "av2-sensor": (15.3, 15.5), "womd": (8.9, 9.1), "scenarionet": (18.5, 20.5)}
EGO_TRAVEL_M = {"av2": (50.0, 60.0), "av2-sensor": (65.0, 78.0), "womd": (22.0, 30.0), "scenarionet": (25.0, 240.0)}
STOPPED_EGO = {"scene-0553"}  # README: this nuScenes scene has a stopped ego


def _need(source: str) -> Path:
    folder = DATA / SAMPLE_DIR[source]
    if not folder.is_dir():
        pytest.skip(f"real {source} sample not found at {folder} (needs ../shared/data or $RAD2_SHARED_DATA)")
    return folder


_CACHE: dict[str, list[Clip]] = {}


def _clips(source: str) -> list[Clip]:
    folder = _need(source)
    if source not in _CACHE:
        _CACHE[source] = list(READERS[source](folder))
    return _CACHE[source]


def _nearest_dist(queries: np.ndarray, points: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Distance (Q,) from each query (Q, 2) to its nearest point (P, 2); numpy only."""
    out = np.empty(len(queries))
    for i in range(0, len(queries), chunk):
        q = queries[i:i + chunk]
        out[i:i + chunk] = np.sqrt(((q[:, None, :] - points[None, :, :]) ** 2).sum(-1).min(1))
    return out


def _ego_travel(c: Clip) -> float:
    e = c.ego_index
    v = c.valid[e]
    return float(np.hypot(np.diff(c.x[e][v]), np.diff(c.y[e][v])).sum())


# --- real data --------------------------------------------------------------------


@pytest.mark.parametrize("source", list(READERS))
def test_clip_count_and_contract(source):
    clips = _clips(source)
    assert len(clips) == EXPECTED_CLIPS[source]
    assert len({c.clip_id for c in clips}) == len(clips)
    for c in clips:
        n, t = c.num_tracks, c.num_steps
        assert c.source == source and c.scenario == "unknown" and c.dt == pytest.approx(0.1)
        for name in ("x", "y", "yaw", "vx", "vy", "length", "width", "valid"):
            assert getattr(c, name).shape == (n, t), name
        assert c.valid.dtype == bool and c.track_ids.shape == (n,) and c.kinds.shape == (n,)
        assert set(c.kinds) <= set(TRACK_KINDS)
        for name in ("x", "y", "yaw", "vx", "vy", "length", "width"):
            arr = getattr(c, name)
            assert np.all(np.isfinite(arr)), name
            assert np.all(arr[~c.valid] == 0.0), f"{name} not zero on invalid steps"
        assert np.all(c.length[c.valid] > 0) and np.all(c.width[c.valid] > 0)
        assert np.all(np.abs(c.yaw[c.valid]) <= np.pi + 1e-9)
        assert {m.kind for m in c.map} <= set(MAP_KINDS)
        assert len({m.element_id for m in c.map}) == len(c.map)
        for m in c.map:
            assert m.xs.shape == m.ys.shape and m.xs.size >= 1
        for m in c.map_of_kind("drivable_area"):
            assert m.xs.size >= 3 and not (m.xs[0] == m.xs[-1] and m.ys[0] == m.ys[-1])


@pytest.mark.parametrize("source", list(READERS))
def test_ego_duration_speed_and_route(source):
    for c in _clips(source):
        lo, hi = DURATION_S[source]
        assert lo <= c.duration_s <= hi, (c.clip_id, c.duration_s)
        e = c.ego_index
        assert c.kinds[e] == "vehicle"
        assert c.valid[e].mean() >= 0.9
        speed = np.hypot(c.vx[e], c.vy[e])[c.valid[e]]
        assert speed.max() < 40.0
        travel = _ego_travel(c)
        if c.clip_id in STOPPED_EGO:
            assert travel < 2.0 and speed.max() < 1.0
        else:
            lo, hi = EGO_TRAVEL_M[source]
            assert lo <= travel <= hi, (c.clip_id, travel)
        routes = c.map_of_kind("route")
        assert len(routes) == 1
        r = routes[0]
        first = np.flatnonzero(c.valid[e])[0]
        assert np.hypot(r.xs[0] - c.x[e, first], r.ys[0] - c.y[e, first]) < 0.5
        steps = np.hypot(np.diff(r.xs), np.diff(r.ys))
        assert steps.max() < 1.5  # ~1 m spacing
        assert steps.sum() >= travel - 1.0 + 29.0  # logged path plus the 30 m extension


@pytest.mark.parametrize("source", list(READERS))
def test_vehicles_are_near_lanes(source):
    for c in _clips(source):
        lanes = c.map_of_kind("lane_center")
        assert lanes, c.clip_id
        pts = np.concatenate([np.stack([m.xs, m.ys], 1) for m in lanes])
        # Moving vehicles only: parked cars (lots, kerbs) legitimately sit metres off lanes.
        moving = c.valid & (c.kinds == "vehicle")[:, None] & (np.hypot(c.vx, c.vy) > 2.0)
        d = _nearest_dist(np.stack([c.x[moving], c.y[moving]], 1)[::3], pts)
        assert moving.sum() > 100 and np.median(d) < 2.0, (c.clip_id, float(np.median(d)))
        e = c.ego_index
        de = _nearest_dist(np.stack([c.x[e][c.valid[e]], c.y[e][c.valid[e]]], 1), pts)
        assert np.median(de) < 2.0, (c.clip_id, float(np.median(de)))


# --- bad input: paths --------------------------------------------------------------


@pytest.mark.parametrize("source", list(READERS))
def test_missing_and_empty_paths(source, tmp_path):
    with pytest.raises(Rad2InputError, match="does not exist") as err:
        list(READERS[source](tmp_path / "nope"))
    assert str(tmp_path / "nope") in str(err.value)
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.txt").write_text("nothing here")
    with pytest.raises(Rad2InputError, match="no .* files found") as err:
        list(READERS[source](tmp_path / "empty"))
    assert str(tmp_path / "empty") in str(err.value)


def test_vehicles_are_longer_than_wide_on_real_data(shared_data):
    """ScenarioNet's nuScenes converter swaps the ego's length and width; the adapter undoes it."""
    from rad2cli.data.sources import av2, scenarionet, womd

    for mod, sub in ((av2, "av2"), (womd, "womd"), (scenarionet, "scenarionet")):
        for c in mod.read(shared_data / sub):
            e = c.ego_index
            assert 3.5 < np.median(c.length[e][c.valid[e]]) < 6.0, c.clip_id
            assert 1.5 < np.median(c.width[e][c.valid[e]]) < 2.5, c.clip_id
            veh = np.flatnonzero(np.asarray(c.kinds) == "vehicle")
            longer = [np.median(c.length[i][c.valid[i]]) >= np.median(c.width[i][c.valid[i]]) for i in veh
                      if c.valid[i].any()]
            assert np.mean(longer) > 0.95, c.clip_id
