"""Argoverse 2 sensor logs: the frame maths, the shared sample, and bad input.

The sample (one 15.5 s Pittsburgh log) is non-commercial data kept in ``../shared/data``
(or ``$RAD2_SHARED_DATA``); tests that need it skip when it is absent. Corrupted copies
are written only into pytest's tmp_path.
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import numpy as np
import pytest
from source_records import shared_data
from typer.testing import CliRunner

from rad2cli.data.sources import av2_sensor
from rad2cli.errors import Rad2InputError

DATA = shared_data()
LOG_ID = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
PARKED = "400813eb-458d-45bc-ae11-7e9e50755bdb"  # a REGULAR_VEHICLE parked for the whole log


def _log() -> Path:
    log = DATA / "av2" / "sensor_logs" / LOG_ID
    if not log.is_dir():
        pytest.skip(f"real av2 sensor-log sample not found at {log} (needs ../shared/data or $RAD2_SHARED_DATA)")
    return log


_CACHE: dict = {}


def _clip():
    if "clip" not in _CACHE:
        _CACHE["clip"] = av2_sensor.read_log(_log())
    return _CACHE["clip"]


# --- maths ---------------------------------------------------------------------------


def test_slerp_and_pose_interpolation_known_answers():
    half = np.sqrt(0.5)
    q0 = np.array([[1.0, 0.0, 0.0, 0.0]])
    q90 = np.array([[half, 0.0, 0.0, half]])  # 90° about z
    mid = av2_sensor.slerp(q0, q90, np.array([0.5]))
    assert av2_sensor.quat_yaw(mid)[0] == pytest.approx(np.pi / 4)
    # q and -q are one rotation: the short way from 0° to 90° still passes 45°, not 225°.
    assert av2_sensor.quat_yaw(av2_sensor.slerp(q0, -q90, np.array([0.5])))[0] == pytest.approx(np.pi / 4)
    t = np.array([0, 100_000_000], np.int64)  # ns
    q, p = av2_sensor.interpolate_poses(t, np.concatenate([q0, q90]), np.array([[0.0, 0, 0], [2.0, 4.0, 0]]),
                                        np.array([25_000_000, 100_000_000], np.int64))
    assert p[0] == pytest.approx([0.5, 1.0, 0.0]) and p[1] == pytest.approx([2.0, 4.0, 0.0])
    assert av2_sensor.quat_yaw(q) == pytest.approx([np.pi / 8, np.pi / 2])


def test_ego_to_city_known_answer():
    # Ego at (10, 20) heading 90°: a box 5 m ahead and 1 m left, itself turned 30°,
    # sits at (10 - 1, 20 + 5) heading 120° in the city frame.
    half = np.sqrt(0.5)
    pose_q = np.array([[half, 0.0, 0.0, half]])
    box_q = np.array([[np.cos(np.pi / 12), 0.0, 0.0, np.sin(np.pi / 12)]])
    xy, yaw = av2_sensor.ego_to_city(pose_q, np.array([[10.0, 20.0, 1.0]]), box_q, np.array([[5.0, 1.0, 0.5]]))
    assert xy[0] == pytest.approx([9.0, 25.0]) and yaw[0] == pytest.approx(2 * np.pi / 3)


def test_finite_difference_uses_observed_neighbours_only():
    times = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    x = np.array([[0.0, 1.0, 2.0, 99.0, 5.0, 7.0]])
    valid = np.array([[True, True, True, False, True, True]])
    v = av2_sensor.finite_difference(x, valid, times)
    assert v[0] == pytest.approx([10.0, 10.0, 10.0, 0.0, 20.0, 20.0])


# --- the sample ----------------------------------------------------------------------


def test_sample_clip_shape_kinds_and_ego():
    c = _clip()
    assert c.clip_id == LOG_ID and c.source == "av2-sensor" and c.dt == pytest.approx(0.1)
    assert c.num_tracks == 115 and c.num_steps == 155  # 114 annotated tracks + the ego; 15.4 s
    assert c.track_ids[c.ego_index] == "AV" and c.kinds[c.ego_index] == "vehicle"
    assert c.valid[c.ego_index].all()
    assert c.length[c.ego_index, 0] == pytest.approx(av2_sensor.EGO_LENGTH_M)
    kinds = dict(zip(*np.unique(c.kinds, return_counts=True)))
    # REGULAR_VEHICLE, BOX_TRUCK, TRUCK_CAB, VEHICULAR_TRAILER → vehicle; PEDESTRIAN, STROLLER
    # → pedestrian; BICYCLE, MOTORCYCLE → cyclist; BOLLARD, CONSTRUCTION_CONE → static.
    assert kinds == {"vehicle": 75, "pedestrian": 18, "cyclist": 11, "static": 11}
    # Real cuboid sizes, not kind defaults.
    i = list(c.track_ids).index(PARKED)
    assert 4.0 < c.length[i, 0] < 5.5 and c.length[i, 0] != 4.5


def test_city_frame_position_is_the_ego_frame_cuboid_moved_by_the_pose():
    """Hand-checked: the parked car's cuboid is (55.06, -11.15, 0.85) m in the ego frame at
    sweep 0 and (-11.50, -0.26, 0.37) m at sweep 139 (the ego drove past it); rotated and
    shifted by the ego pose of each sweep (city_SE3_egovehicle rows at those timestamps:
    q = (0.97020, 0.00178, -0.01509, -0.24185), t = (5173.484, 2418.674, 66.946) and
    q = (0.99929, -0.01171, -0.01696, 0.03158), t = (5228.454, 2384.018, 69.251)) both
    land on the same spot, (5216.82, 2382.99) and (5216.99, 2383.04). Yaw: pose yaw
    −0.4888 + box yaw −0.0946 = −0.583 rad, and 0.0632 − 0.6458 = −0.583 rad. Steps 0 and
    139 fall within 20 µs of those sweeps."""
    c = _clip()
    i = list(c.track_ids).index(PARKED)
    assert c.valid[i, 0] and c.valid[i, 139]
    assert (c.x[i, 0], c.y[i, 0]) == (pytest.approx(5216.819, abs=0.01), pytest.approx(2382.988, abs=0.01))
    assert (c.x[i, 139], c.y[i, 139]) == (pytest.approx(5216.987, abs=0.01), pytest.approx(2383.039, abs=0.01))
    assert c.yaw[i, 0] == pytest.approx(-0.583, abs=0.002) and c.yaw[i, 139] == pytest.approx(-0.582, abs=0.002)
    # The ego is the box centre, 1.339 m ahead of the rear axle (the pose's origin).
    e = c.ego_index
    assert c.x[e, 0] == pytest.approx(5173.484 + 1.339 * np.cos(c.yaw[e, 0]), abs=0.03)
    assert c.y[e, 0] == pytest.approx(2418.674 + 1.339 * np.sin(c.yaw[e, 0]), abs=0.03)


def test_log_replay_is_collision_free_and_on_pace():
    """The other sources' sanity test (tests/sim/test_log_replay_sanity.py), on this log."""
    path = Path(__file__).resolve().parents[2] / "sim" / "test_log_replay_sanity.py"
    spec = importlib.util.spec_from_file_location("_log_replay_sanity", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod._check([_clip()])
    assert not res.collided.any()


def test_track_that_leaves_and_reenters_keeps_one_row(log_copy):
    from pyarrow import feather

    ann = log_copy / "annotations.feather"
    df = feather.read_table(ann).to_pandas()
    sweeps = np.unique(df.timestamp_ns)
    gone = (df.track_uuid == PARKED) & df.timestamp_ns.between(sweeps[40], sweeps[59])
    feather.write_feather(df[~gone].reset_index(drop=True), ann)
    c = av2_sensor.read_log(log_copy)
    i = list(c.track_ids).index(PARKED)
    assert list(c.track_ids).count(PARKED) == 1
    assert c.valid[i, :39].all() and not c.valid[i, 41:59].any() and c.valid[i, 61:].all()
    assert np.all(c.x[i, 41:59] == 0.0)
    ref = _clip()
    j = list(ref.track_ids).index(PARKED)
    assert c.x[i, 100] == pytest.approx(ref.x[j, 100]) and c.y[i, 20] == pytest.approx(ref.y[j, 20])


# --- bad input -----------------------------------------------------------------------


@pytest.fixture
def log_copy(tmp_path) -> Path:
    dst = tmp_path / LOG_ID
    shutil.copytree(_log(), dst)
    return dst


def _raises(path: Path, *needles) -> str:
    with pytest.raises(Rad2InputError) as err:
        list(av2_sensor.read(path))
    msg = str(err.value)
    assert "\n" not in msg
    for needle in needles:
        assert str(needle) in msg, (needle, msg)
    return msg


def _edit(path: Path, edit) -> None:
    import pyarrow as pa
    from pyarrow import feather

    feather.write_feather(pa.Table.from_pandas(edit(feather.read_table(path).to_pandas()), preserve_index=False),
                          path)


@pytest.mark.parametrize("name", [av2_sensor.ANNOTATIONS, av2_sensor.POSES])
def test_truncated_feather(log_copy, name):
    f = log_copy / name
    f.write_bytes(f.read_bytes()[:3000])
    _raises(log_copy, f, "unreadable feather")


@pytest.mark.parametrize(("name", "column"), [(av2_sensor.ANNOTATIONS, "tx_m"), (av2_sensor.ANNOTATIONS, "qz"),
                                              (av2_sensor.ANNOTATIONS, "category"), (av2_sensor.POSES, "qw"),
                                              (av2_sensor.POSES, "timestamp_ns")])
def test_missing_column(log_copy, name, column):
    f = log_copy / name
    _edit(f, lambda df: df.drop(columns=[column]))
    _raises(log_copy, f, f"missing column {column}", f"field {column}", f"clip {LOG_ID}")


@pytest.mark.parametrize(("name", "column"), [(av2_sensor.ANNOTATIONS, "ty_m"), (av2_sensor.ANNOTATIONS, "width_m"),
                                              (av2_sensor.ANNOTATIONS, "qx"), (av2_sensor.POSES, "tx_m"),
                                              (av2_sensor.POSES, "qz")])
@pytest.mark.parametrize("bad", [np.nan, np.inf])  # NaN is stored as an Arrow null, inf as a float
def test_nan(log_copy, name, column, bad):
    f = log_copy / name

    def poison(df):
        df.loc[df.index[len(df) // 2], column] = bad
        return df

    _edit(f, poison)
    _raises(log_copy, f, "non-finite", f"field {column}", f"clip {LOG_ID}", "row ")


@pytest.mark.parametrize("name", [av2_sensor.ANNOTATIONS, av2_sensor.POSES])
@pytest.mark.parametrize("scale", [0.0, 2.0])
def test_bad_quaternion(log_copy, name, scale):
    f = log_copy / name

    def scale_row(df):
        r = df.index[7]
        for c in ("qw", "qx", "qy", "qz"):
            df.loc[r, c] *= scale
        return df

    _edit(f, scale_row)
    _raises(log_copy, f, "quaternion", "field qw")


def test_missing_and_corrupt_map_json(log_copy):
    map_json = next(log_copy.glob("map/log_map_archive_*.json"))
    map_json.write_bytes(map_json.read_bytes()[:1000])
    _raises(log_copy, map_json, "JSON")
    map_json.unlink()
    _raises(log_copy, log_copy, "log_map_archive", "field map")


def test_missing_poses_and_sweeps_outside_them(log_copy):
    poses = log_copy / av2_sensor.POSES
    saved = poses.read_bytes()
    poses.unlink()
    _raises(log_copy, poses, "missing")
    poses.write_bytes(saved)
    ann = log_copy / av2_sensor.ANNOTATIONS
    first = int(np.unique(_table(ann).timestamp_ns)[5])
    _edit(poses, lambda df: df[df.timestamp_ns > first])
    _raises(log_copy, ann, "outside the ego poses", "field timestamp_ns")


def test_short_log_and_bad_sizes(log_copy):
    ann = log_copy / av2_sensor.ANNOTATIONS
    saved = ann.read_bytes()
    sweeps = np.unique(_table(ann).timestamp_ns)
    _edit(ann, lambda df: df[df.timestamp_ns < sweeps[40]])
    _raises(log_copy, "shorter than 5 s", f"clip {LOG_ID}")
    ann.write_bytes(saved)

    def shrink(df):
        df.loc[df.index[3], "length_m"] = -1.0
        return df

    _edit(ann, shrink)
    _raises(log_copy, ann, "positive", "field length_m")


def _table(path: Path):
    from pyarrow import feather

    return feather.read_table(path).to_pandas()


def test_cli_ingest_and_bad_input(log_copy, rad2_home):
    from rad2cli.cli.main import app

    runner = CliRunner()
    res = runner.invoke(app, ["ingest", "av2-sensor", str(log_copy), "--name", "pit"])
    assert res.exit_code == 0, res.output
    assert "1 clips" in res.stdout
    f = log_copy / av2_sensor.ANNOTATIONS
    f.write_bytes(f.read_bytes()[:3000])
    res = runner.invoke(app, ["ingest", "av2", str(log_copy.parent), "--name", "broken"])
    assert res.exit_code == 2
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and str(f) in lines[0]
    assert not (rad2_home / "datasets" / "broken").exists()
