"""Real-log adapters (av2, womd, scenarionet) on the shared samples, plus bad input.

The samples are non-commercial data kept outside the repo in ``../shared/data`` (or
``$RAD2_SHARED_DATA``); tests that need them skip when absent. Corrupted copies are
written only into pytest's tmp_path.
"""

from __future__ import annotations

import os
import pickle
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from rad2cli.data.clip import MAP_KINDS, TRACK_KINDS, Clip
from rad2cli.data.sources import av2, av2_sensor, common, scenarionet, womd
from rad2cli.errors import Rad2InputError
from rad2cli.safe_pickle import safe_load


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


def test_source_specific_maps_and_counts():
    a = _clips("av2")[0]
    assert a.ego_track_id == "AV" and a.num_tracks == 58 and a.num_steps == 110
    assert a.map_of_kind("drivable_area") and a.map_of_kind("crosswalk") and a.map_of_kind("lane_boundary")
    if (DATA / "womd").is_dir():
        w = _clips("womd")[0]
        assert w.num_tracks == 257 and w.num_steps == 91 and w.ego_index == 256
        assert (w.kinds == "vehicle").sum() == 189 and (w.kinds == "pedestrian").sum() == 68
        assert not w.map_of_kind("drivable_area") and w.map_of_kind("road_edge")


def test_av2_boundary_average_matches_stored_centreline():
    # The map stores centrelines; the fallback (mean of resampled boundaries) should agree.
    import json

    folder = _need("av2")
    data = json.loads(next(folder.rglob("log_map_archive_*.json")).read_text())
    errs = []
    for lane in data["lane_segments"].values():
        xy = lambda pts: (np.array([p["x"] for p in pts]), np.array([p["y"] for p in pts]))  # noqa: E731
        cx, cy = common.lane_centre_from_boundaries(xy(lane["left_lane_boundary"]), xy(lane["right_lane_boundary"]))
        sx, sy = xy(lane["centerline"])
        d = _nearest_dist(np.stack([cx, cy], 1), np.stack([sx, sy], 1))
        errs.append(np.median(d))
    assert np.median(errs) < 0.5


# --- common helpers ---------------------------------------------------------------


def test_resample_2hz_to_10hz_interpolates_and_keeps_validity():
    times = np.array([0.0, 0.5, 1.0, 1.5])
    x = np.array([[0.0, 1.0, 2.0, 3.0]])
    yaw = np.array([[np.pi - 0.1, -np.pi + 0.1, 0.0, 0.0]])  # crosses ±pi between samples 0 and 1
    valid = np.array([[True, True, True, False]])
    out, v = common.resample_tracks(times, {"x": x, "yaw": yaw}, valid, 0.1)
    assert v.shape == (1, 16)
    assert v[0, :11].all() and not v[0, 11:].any()  # (1.0, 1.5) has an invalid neighbour
    assert out["x"][0, 3] == pytest.approx(0.6)
    # Passes through pi (the short way), not through 0.
    assert out["yaw"][0, 2] == pytest.approx(np.pi - 0.02) and out["yaw"][0, 3] == pytest.approx(-np.pi + 0.02)
    assert np.all(out["x"][0, 11:] == 0.0)
    same, _ = common.resample_tracks(np.arange(4) * 0.1, {"x": x}, valid, 0.1)
    assert same["x"] is x


def test_route_for_a_stopped_ego_is_the_extension():
    t = 60
    r = common.route_from_ego(np.full(t, 5.0), np.zeros(t), np.full(t, np.pi / 2), np.ones(t, bool))
    assert r.kind == "route" and r.xs[0] == 5.0 and r.ys[0] == 0.0
    assert r.ys[-1] == pytest.approx(30.0) and np.allclose(r.xs, 5.0)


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


# --- bad input: av2 ---------------------------------------------------------------


@pytest.fixture
def av2_copy(tmp_path) -> tuple[Path, Path]:
    src = next(_need("av2").rglob("scenario_*.parquet")).parent
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    return next(dst.glob("scenario_*.parquet")), next(dst.glob("log_map_archive_*.json"))


def _rewrite_parquet(path: Path, edit) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    df = pq.read_table(path).to_pandas()
    pq.write_table(pa.Table.from_pandas(edit(df), preserve_index=False), path)


def _raises(reader, path, *needles) -> str:
    with pytest.raises(Rad2InputError) as err:
        list(reader(path))
    msg = str(err.value)
    assert "\n" not in msg
    for needle in needles:
        assert str(needle) in msg, (needle, msg)
    return msg


def test_av2_truncated_parquet(av2_copy):
    pq_file, _ = av2_copy
    pq_file.write_bytes(pq_file.read_bytes()[:5000])
    _raises(av2.read, pq_file.parent, pq_file, "parquet")


def test_av2_missing_column(av2_copy):
    pq_file, _ = av2_copy
    _rewrite_parquet(pq_file, lambda df: df.drop(columns=["position_x"]))
    _raises(av2.read, pq_file, pq_file, "field position_x")


def test_av2_nan_on_valid_step(av2_copy):
    pq_file, _ = av2_copy

    def poison(df):
        df.loc[df.index[(df.track_id == "AV") & (df.timestep == 30)], "position_y"] = np.nan
        return df

    _rewrite_parquet(pq_file, poison)
    _raises(av2.read, pq_file, pq_file, "field position_y", "non-finite", "clip 0a1e6f0a")


def test_av2_short_clip_and_no_ego(av2_copy):
    pq_file, _ = av2_copy
    _rewrite_parquet(pq_file, lambda df: df[df.timestep < 40])
    _raises(av2.read, pq_file, pq_file, "shorter than 5 s")
    shutil.copy(next(_need("av2").rglob("scenario_*.parquet")), pq_file)
    _rewrite_parquet(pq_file, lambda df: df[df.track_id != "AV"])
    _raises(av2.read, pq_file, pq_file, "ego track 'AV' not found")


def test_av2_corrupt_map_json(av2_copy):
    pq_file, map_file = av2_copy
    map_file.write_bytes(map_file.read_bytes()[:1000])
    _raises(av2.read, pq_file.parent, map_file, "JSON")
    map_file.unlink()
    _raises(av2.read, pq_file.parent, pq_file, "log_map_archive")


# --- bad input and framing: womd ----------------------------------------------------


def _varint(n: int) -> bytes:
    n &= (1 << 64) - 1
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _f(num: int, wt: int, payload: bytes) -> bytes:
    key = _varint(num << 3 | wt)
    return key + (_varint(len(payload)) + payload if wt == 2 else payload)


def _scenario(num_steps=60, sdc=0, nan_at=None, packed_times=True) -> bytes:
    """A minimal Scenario: two tracks driving along +x, one lane, one crosswalk."""
    times = [0.1 * i for i in range(num_steps)]
    msg = (_f(1, 2, struct.pack(f"<{num_steps}d", *times)) if packed_times
           else b"".join(_f(1, 1, struct.pack("<d", t)) for t in times))
    for k in range(2):
        states = b""
        for i in range(num_steps):
            x = float("nan") if nan_at == (k, i) else 5.0 * 0.1 * i + 10 * k
            st = (_f(2, 1, struct.pack("<d", x)) + _f(3, 1, struct.pack("<d", 0.0))
                  + b"".join(_f(n, 5, struct.pack("<f", v))
                             for n, v in ((5, 4.0), (6, 1.8), (8, 0.0), (9, 5.0), (10, 0.0)))
                  + _f(11, 0, _varint(1)))
            states += _f(3, 2, st)
        msg += _f(2, 2, _f(1, 0, _varint(100 + k)) + _f(2, 0, _varint(1)) + states)
    msg += _f(5, 2, b"synthetic-scenario") + _f(6, 0, _varint(sdc))
    point = lambda x, y: _f(1, 1, struct.pack("<d", x)) + _f(2, 1, struct.pack("<d", y))  # noqa: E731
    lane = b"".join(_f(8, 2, point(float(x), 0.0)) for x in range(0, 60))
    msg += _f(8, 2, _f(1, 0, _varint(7)) + _f(3, 2, _f(2, 0, _varint(2)) + lane))
    cw = b"".join(_f(1, 2, point(x, y)) for x, y in ((20, -3), (22, -3), (22, 3), (20, 3)))
    msg += _f(8, 2, _f(1, 0, _varint(8)) + _f(8, 2, cw))
    return msg


def _tfrecord(*payloads: bytes) -> bytes:
    out = b""
    for p in payloads:
        header = struct.pack("<Q", len(p))
        out += header + struct.pack("<I", womd.masked_crc(header)) + p + struct.pack("<I", womd.masked_crc(p))
    return out


def test_crc32c_known_answer():
    assert womd.crc32c(b"123456789") == 0xE3069283


def test_womd_synthetic_records_decode(tmp_path):
    path = tmp_path / "two.tfrecord-00000-of-00001"
    path.write_bytes(_tfrecord(_scenario(), _scenario(sdc=1, packed_times=False)))
    clips = list(womd.read(tmp_path))
    assert [c.ego_track_id for c in clips] == ["100", "101"]
    c = clips[0]
    assert c.num_steps == 60 and c.duration_s == pytest.approx(5.9)
    assert c.x[0, 10] == pytest.approx(5.0) and c.length[0, 0] == pytest.approx(4.0)
    assert {m.kind for m in c.map} == {"lane_center", "crosswalk", "route"}
    cw = c.map_of_kind("crosswalk")[0]
    assert cw.xs[0] == cw.xs[-1] and cw.xs.size == 5


def test_womd_truncated_record(tmp_path):
    src = _need("womd") / "womd_scenario_input.tfrecord"
    path = tmp_path / "cut.tfrecord"
    path.write_bytes(src.read_bytes()[:-100])
    _raises(womd.read, path, path, "truncated", "record 0")
    path.write_bytes(_tfrecord(_scenario()) + _tfrecord(_scenario())[:30])
    _raises(womd.read, path, path, "truncated", "record 1")


def test_womd_corrupt_payload_and_bad_protobuf(tmp_path):
    data = bytearray((_need("womd") / "womd_scenario_input.tfrecord").read_bytes())
    data[5000] ^= 0xFF
    path = tmp_path / "flip.tfrecord"
    path.write_bytes(bytes(data))
    _raises(womd.read, path, path, "CRC", "record 0")
    path.write_bytes(_tfrecord(b"\x0a\xff\xff\x01abc"))  # length-delimited field running past the end
    _raises(womd.read, path, path, "protobuf", "record 0")


def test_womd_nan_short_and_no_ego(tmp_path):
    path = tmp_path / "bad.tfrecord"
    path.write_bytes(_tfrecord(_scenario(nan_at=(1, 7))))
    _raises(womd.read, path, path, "field center_x", "clip synthetic-scenario")
    path.write_bytes(_tfrecord(_scenario(num_steps=30)))
    _raises(womd.read, path, path, "shorter than 5 s")
    path.write_bytes(_tfrecord(_scenario(sdc=5)))
    _raises(womd.read, path, path, "sdc_track_index")


# --- bad input: scenarionet ---------------------------------------------------------


@pytest.fixture
def sn_scene(tmp_path) -> tuple[Path, dict]:
    src = _need("scenarionet") / "nuscenes_2" / "0.pkl"
    if not src.is_file():
        pytest.skip(f"{src} not found")
    return tmp_path / "scene.pkl", safe_load(src)


def test_scenarionet_index_files_are_skipped(sn_scene, tmp_path):
    path, scene = sn_scene
    path.write_bytes(pickle.dumps(scene, protocol=4))
    # An index file is never opened, even a hostile one.
    (tmp_path / "dataset_summary.pkl").write_bytes(b"garbage")
    (tmp_path / "dataset_mapping.pkl").write_bytes(b"garbage")
    assert [c.clip_id for c in scenarionet.read(tmp_path)] == ["scene-0757"]


def test_scenarionet_truncated_pickle(sn_scene):
    path, scene = sn_scene
    data = pickle.dumps(scene, protocol=4)
    path.write_bytes(data[: len(data) // 3])
    _raises(scenarionet.read, path, path, "pickle")


def test_scenarionet_malicious_pickle_is_not_run(sn_scene, tmp_path):
    path, scene = sn_scene
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"echo pwned > {marker}",))

    scene["metadata"]["note"] = Evil()
    path.write_bytes(pickle.dumps(scene, protocol=4))
    _raises(scenarionet.read, tmp_path, path, "forbidden class", "system")
    assert not marker.exists()


def test_scenarionet_nan_short_and_no_ego(sn_scene):
    path, scene = sn_scene
    ego = scene["metadata"]["sdc_id"]
    pos = scene["tracks"][ego]["state"]["position"]
    pos[12, 0] = np.inf
    path.write_bytes(pickle.dumps(scene, protocol=4))
    _raises(scenarionet.read, path, path, "non-finite", "field state.position", "clip scene-0757")
    pos[12, 0] = 0.0
    saved = scene["metadata"].pop("sdc_id")
    path.write_bytes(pickle.dumps(scene, protocol=4))
    _raises(scenarionet.read, path, path, "sdc_id")
    scene["metadata"]["sdc_id"] = saved
    for track in scene["tracks"].values():
        for key, arr in list(track["state"].items()):
            track["state"][key] = arr[:40]
    scene["metadata"].pop("ts", None)
    path.write_bytes(pickle.dumps(scene, protocol=4))
    _raises(scenarionet.read, path, path, "shorter than 5 s")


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
