"""The clip tables' schema (``data/schema``): clips → tables → clips round trip (rows only
from a track's first to last valid step), each table's columns and types checked, the
structure and plausibility bounds of a clip (one line naming file, clip, field), and the
checks on rows read back."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from dataset_files import small_dataset

from rad2cli.data.clip import MapElement
from rad2cli.data.parquet_io import write_table
from rad2cli.data.schema import (
    MAX_ABS_COORD_M,
    SCHEMAS,
    check_table_schema,
    clip_origin,
    clips_to_tables,
    tables_to_clips,
    validate_clip,
)
from rad2cli.data.store import open_dataset
from rad2cli.errors import Rad2InputError


def test_clips_to_tables_and_back(clip_factory):
    a, b = clip_factory("a"), clip_factory("b", steps=61)
    t = clips_to_tables([a, b])
    assert {k: t[k].num_rows for k in t} == {"clips": 2, "tracks": 3 * 81 - 5 + 3 * 61 - 5, "map": 14, "signals": 0}
    assert all(t[k].schema == SCHEMAS[k] for k in t)
    ped = t["tracks"].filter(pa.compute.equal(t["tracks"]["track_id"], "ped"))
    assert ped["step"].to_pylist()[:2] == [5, 6]  # stored from its first valid step
    back = tables_to_clips(t["clips"].to_pandas(), t["tracks"], t["map"])
    for want, got in zip((a, b), back):
        assert (got.clip_id, got.num_steps, list(got.track_ids)) == (want.clip_id, want.num_steps, ["ego", "lead", "ped"])
        np.testing.assert_array_equal(got.valid, want.valid)
        np.testing.assert_allclose(got.x[got.valid], want.x[want.valid])
        assert not got.x[~got.valid].any()  # the factory's pedestrian stands at x = 40 while unobserved: not stored
        np.testing.assert_allclose(got.map[5].xs, want.map[5].xs)
    assert back[1].map[0].kind == "lane_center" and back[0].signals == ()


def test_clip_origin_is_the_first_valid_ego_position(clip_factory):
    c = clip_factory()
    c.valid[0, :3] = False
    c.x[0, :3] = 0.0
    assert clip_origin(c) == (pytest.approx(3.0), 0.0)


def test_check_table_schema_names_the_column():
    tracks = clips_to_tables([])["tracks"]
    check_table_schema(tracks.cast(pa.schema([f.with_type(pa.float64()) if f.name == "yaw" else f
                                              for f in tracks.schema])), "tracks", "t.parquet")  # float widths
    with pytest.raises(Rad2InputError, match="missing column 'vx'") as e:
        check_table_schema(tracks.drop(["vx"]), "tracks", "t.parquet")
    assert (e.value.file, e.value.field) == ("t.parquet", "vx")
    bad = tracks.set_column(3, "x", pa.array([], pa.string()))
    with pytest.raises(Rad2InputError, match="column 'x' has type string, expected double"):
        check_table_schema(bad, "tracks", "t.parquet")


def _with_map_value(clip, value: float):
    m = clip.map[0]
    xs = m.xs.copy()
    xs[3] = value
    return type(clip)(**{**clip.__dict__, "map": (MapElement(m.element_id, m.kind, xs, m.ys),) + clip.map[1:]})


@pytest.mark.parametrize("change, field", [
    (lambda c: _with_map_value(c, c.x[0, 0] + 1.5 * MAX_ABS_COORD_M), "xs"),
    (lambda c: _with_map_value(c, 1e304), "xs"),
    (lambda c: c.length.__setitem__((1, 4), 31.0), "length"),
    (lambda c: c.width.__setitem__((0, 4), 0.0), "width"),
    (lambda c: c.vx.__setitem__((1, 4), 101.0), "vx"),
    (lambda c: c.yaw.__setitem__((1, 4), np.inf), "yaw"),
    (lambda c: c.x.__setitem__((1, 4), 2e7), "x"),
])
def test_bounds_refuse_naming_clip_and_field(clip_factory, change, field):
    c = clip_factory("c7")
    c = change(c) or c
    with pytest.raises(Rad2InputError) as e:
        validate_clip(c, file="f.parquet")
    assert (e.value.file, e.value.clip, e.value.field) == ("f.parquet", "c7", field)


def test_bounds_accept_far_but_plausible_frames(clip_factory):
    """A UTM-like frame (northing 5e6 m) and a 30 m box pass; the origin is the ego's first position."""
    c = clip_factory("utm")
    shift = lambda a: a + 5e6
    c = type(c)(**{**c.__dict__, "y": shift(c.y),
                   "map": tuple(MapElement(m.element_id, m.kind, m.xs, shift(m.ys)) for m in c.map)})
    c.length[1] = 30.0
    validate_clip(c)


@pytest.mark.parametrize("change, field, msg", [
    (lambda c: {"clip_id": ""}, "clip_id", "empty clip id"),
    (lambda c: {"dt": 0.0}, "dt", "out of range"),
    (lambda c: {"track_ids": np.array(["ego", "ego", "ped"], dtype=object)}, "track_id", "duplicate track ids"),
    (lambda c: {"valid": np.r_[[np.zeros(81, bool)], c.valid[1:]]}, "valid", "ego track has no valid step"),
    (lambda c: {k: getattr(c, k)[:, :41] for k in ("x", "y", "yaw", "vx", "vy", "length", "width", "valid")},
     "num_steps", "shorter than 5 s"),
    (lambda c: {"yaw": c.yaw[:, :10]}, "yaw", "shape"),
    (lambda c: {"map": (MapElement("m", "lane_center", np.zeros(2), np.zeros(3)),)}, "xs", "equal length"),
    (lambda c: {"map": (MapElement("m", "footpath", np.zeros(2), np.zeros(2)),)}, "kind", "unknown map kind"),
])
def test_structure_errors_name_the_table_of_the_field(clip_factory, change, field, msg):
    c = clip_factory("c1")
    c = type(c)(**{**c.__dict__, **change(c)})
    files = {"clips": "clips.parquet", "tracks": "tracks.parquet", "map": "map.parquet"}
    with pytest.raises(Rad2InputError, match=msg) as e:
        validate_clip(c, files=files)
    table = "clips" if field in ("clip_id", "dt", "num_steps") else "map" if msg in ("equal length",
                                                                                       "unknown map kind") else "tracks"
    assert (e.value.file, e.value.field) == (files[table], field)


def test_steps_of_a_track_must_increase(rad2_home, clip_factory):
    ds = small_dataset(clip_factory, 1)
    p = ds.path / "tracks.parquet"
    t = pq.read_table(p)
    order = np.arange(t.num_rows)
    order[[10, 11]] = order[[11, 10]]  # two rows of the ego swapped: same values, steps out of order
    write_table(t.take(order), p)
    with pytest.raises(Rad2InputError, match="steps of a track are not increasing") as e:
        list(open_dataset("d"))
    assert (e.value.clip, e.value.field) == ("c0", "step")


def test_rows_read_back_are_checked(tmp_path, clip_factory):
    t = clips_to_tables([clip_factory("a")])
    cdf = t["clips"].to_pandas()
    cdf.loc[0, "num_steps"] = 1
    with pytest.raises(Rad2InputError, match="num_steps 1 outside") as e:
        tables_to_clips(cdf, t["tracks"], t["map"], file="f")
    assert (e.value.clip, e.value.field) == ("a", "num_steps")
    dup = pa.concat_tables([t["tracks"], t["tracks"].slice(0, 1)])
    with pytest.raises(Rad2InputError, match="duplicate"):
        tables_to_clips(t["clips"].to_pandas(), dup, t["map"])
    no_tracks = t["tracks"].slice(0, 0)
    with pytest.raises(Rad2InputError, match="clip has no track rows"):
        tables_to_clips(t["clips"].to_pandas(), no_tracks, t["map"])
