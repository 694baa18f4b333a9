"""``rad2cli/viz/scene.py``: a clip and a rollout as Rerun entities (rows per step, candidates
coloured by score, BEV images placed in metres), box and colour geometry, and the follow-ego
view (a per-step transform whose frame is the ego's, heading up); read back with Rerun's reader."""

from __future__ import annotations

import dataclasses

import numpy as np
from blueprints import blueprint_display_names
from rerun.chunk import RrdReader

from tiny_scenes import M, STEPS, column

from rad2cli.viz.inspect import summary, verify
from rad2cli.viz.recording import Recorder
from rad2cli.viz.scene import (EGO_VIEW_BOUNDS, bev_composite, box_polygons, ego_view_transforms, log_clip,
                               log_rollout, score_colors)


def _transform_rows(rrd, entity: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times s, translations (T, 3), matrices (T, 9) as stored) of ``entity``'s temporal Transform3D rows."""
    times, tr, mat = [], [], []
    for ch in RrdReader(rrd).stream().to_chunks():
        if ch.entity_path.lstrip("/") != entity or ch.is_static:
            continue
        b = ch.to_record_batch()
        names = b.schema.names
        col = lambda key: b.column(next(n for n in names if n.endswith(key))).to_pylist()  # noqa: E731
        times += [t.total_seconds() if hasattr(t, "total_seconds") else t / 1e9 for t in col("sim_time")]
        tr += [r[0] for r in col(":translation")]
        mat += [r[0] for r in col(":mat3x3")]
    return np.asarray(times, float), np.asarray(tr, float), np.asarray(mat, float)


def test_view_frame_puts_the_ego_at_the_origin_heading_up():
    pose = np.array([[10.0, 5.0, 0.0], [0.0, 0.0, np.pi / 2], [3.0, -2.0, np.pi / 4]])
    tr, mat = ego_view_transforms(pose)
    assert tr.shape == (3, 3) and mat.shape == (3, 3, 3)
    for k, (x, y, yaw) in enumerate(pose):
        def to_world(u, v):
            return mat[k] @ np.array([u, v, 0.0]) + tr[k]

        heading, left = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
        assert np.allclose(to_world(0, 0)[:2], [x, y], atol=1e-5)  # the ego at the view origin
        assert np.allclose(to_world(0, -10)[:2], [x, y] + 10 * heading, atol=1e-5)  # up on screen = ahead
        assert np.allclose(to_world(-4, 0)[:2], [x, y] + 4 * left, atol=1e-5)  # screen left = the ego's left


def test_rollout_logs_the_ego_frame_and_a_follow_view(tmp_path, make_trace):
    trace = make_trace()
    rrd = tmp_path / "ego.rrd"
    with Recorder(rrd, "ego", "sim") as rec:
        log_rollout(rec, trace)
    scene = rec.scenes[0]
    assert scene.ego_view == "sim/c0/0/ego_view" and scene.ego_view_bounds == EGO_VIEW_BOUNDS
    times, tr, mat = _transform_rows(rrd, "sim/c0/0/ego_view")
    steps = len(trace.ego_pose)
    assert np.allclose(times, np.arange(steps) * trace.dt)
    assert np.allclose(tr[:, :2], trace.ego_pose[:, :2], atol=1e-5)
    # stored column-major: the matrix maps a view point ahead of the ego along its logged yaw
    m = mat.reshape(steps, 3, 3).transpose(0, 2, 1)
    ahead = np.einsum("tij,j->ti", m, [0.0, -1.0, 0.0])[:, :2]
    assert np.allclose(ahead, np.stack([np.cos(trace.ego_pose[:, 2]), np.sin(trace.ego_pose[:, 2])], 1), atol=1e-5)
    # the blueprint stored at close names the follow view (one view per scene)
    names = blueprint_display_names(rrd)
    assert "c0 #0 follow ego" in names


def test_scene_without_ego_view_keeps_the_old_layout():
    import rerun.blueprint as rrb

    from rad2cli.viz.recording import SceneTab, build_blueprint

    s = SceneTab(title="t", world="sim/a/0", bev="bev/a/0")
    assert dataclasses.replace(s, ego_view=None).ego_view is None
    build_blueprint(rrb, [s, dataclasses.replace(s, ego_view="sim/a/0/ego_view")], False, "sim")  # both lay out


def test_clip_recording(tmp_path, make_clip):
    with Recorder(tmp_path, "ds-1", "dataset") as rec:
        log_clip(rec, make_clip())
    rrd = tmp_path / "recording.rrd"
    s = summary(rrd)
    e = s["entities"]
    assert s["recording_id"] == "ds-1" and s["application_id"] == "rad2"
    assert s["timelines"] == ["sim_time"]
    assert not s["truncated"]
    for kind in ("lane_center", "lane_boundary", "route", "drivable_area"):
        assert e[f"world/map/{kind}"] == {"rows": 0, "static_rows": 1, "timelines": []}
    # one row per step per kind, even where the pedestrian is not yet observed (empty row)
    assert e["world/agents/vehicle"]["rows"] == STEPS
    assert e["world/agents/pedestrian"]["rows"] == STEPS
    assert e["world/ego"]["rows"] == STEPS
    assert e["world/ego_path"]["static_rows"] == 1
    # the pedestrian appears at step 5: rows 0-4 hold no strip
    ped = column(rrd, "world/agents/pedestrian", "strips")
    assert [len(r or []) for r in ped] == [0] * 5 + [1] * (STEPS - 5)
    # boxes are closed polygons
    ego = column(rrd, "world/ego", "strips")
    assert np.allclose(ego[0][0][0], ego[0][0][-1])
    # drivable area polygon closed: 4 corners + the first again
    road = [ch for ch in RrdReader(rrd).stream().to_chunks() if ch.entity_path == "/world/map/drivable_area"][0]
    strips = road.to_record_batch().column([n for n in road.to_record_batch().schema.names if "strips" in n][0])
    assert len(strips.to_pylist()[0][0]) == 5
    ok, msg = verify(rrd)
    assert ok, msg


def test_rollout_recording(tmp_path, make_trace):
    trace = make_trace()
    assert trace.candidates.shape[:2] == (STEPS, M)
    decisions = int((trace.chosen >= 0).sum())
    with Recorder(tmp_path / "sim.rrd", "sim-1", "sim") as rec:
        log_rollout(rec, trace)
    rrd = tmp_path / "sim.rrd"
    e = summary(rrd)["entities"]
    w = "sim/c0/0"
    for name in ("ego", "ego_path", "ego_log", "agents/vehicle", "agents/pedestrian"):
        assert e[f"{w}/{name}"]["rows"] == STEPS, name
        assert e[f"{w}/{name}"]["timelines"] == ["sim_time"]
    assert e[f"{w}/candidates"]["rows"] == decisions
    assert e[f"{w}/chosen"]["rows"] == decisions
    for b in ("reference", "warped"):
        assert e[f"bev/c0/0/{b}"]["rows"] == STEPS
    assert e["bev/c0/0/warped/candidates"]["rows"] == decisions
    assert e["metrics/c0/0/ttc"]["rows"] == STEPS
    assert e["metrics/c0/0/progress"]["rows"] == STEPS
    assert e["events/c0/0"]["rows"] == len(trace.events)
    # M candidates per decision, each ego + Tp points, coloured by score
    cands = column(rrd, f"{w}/candidates", "strips")
    assert [len(r) for r in cands] == [M] * decisions
    assert len(cands[0][0]) == trace.candidates.shape[2] + 1
    colors = column(rrd, f"{w}/candidates", "colors")
    best = int(trace.chosen[0])
    worst = int(np.argmin(trace.scores[0]))
    assert colors[0][best] != colors[0][worst]
    # collisions are WARN, the rest INFO
    levels = column(rrd, "events/c0/0", "level")
    assert [lv[0] for lv in levels] == ["WARN", "INFO"]
    ttc = column(rrd, "metrics/c0/0/ttc", "scalars")
    assert np.allclose([v[0] for v in ttc], trace.ttc)
    ok, msg = verify(rrd)
    assert ok, msg


def test_geometry_and_colours():
    poly = box_polygons(1.0, 2.0, np.pi / 2, 4.0, 2.0)
    assert poly.shape == (6, 2) and np.allclose(poly[0], poly[-1])
    assert np.allclose(poly[2], [1.0, 4.0], atol=1e-5)  # nose points along yaw = +y
    c = score_colors(np.array([0.0, 0.5, 1.0]))
    assert c.shape == (3, 4) and c.dtype == np.uint8
    assert c[2, 0] > c[0, 0] and c[2, 1] > c[0, 1]  # purple → yellow
    bev = np.zeros((8, 4, 4), np.uint8)
    bev[0] = 255
    bev[4, 0, 0] = 255
    channels = ("drivable", "lane_center", "lane_boundary", "route", "vehicle", "pedestrian_cyclist", "agent_vx", "agent_vy")
    img = bev_composite(bev, channels)
    assert img.shape == (4, 4, 3)
    assert tuple(img[1, 1]) == (70, 70, 70) and tuple(img[0, 0]) == (60, 110, 255)
    learned = bev_composite(np.random.default_rng(0).normal(size=(2, 16, 4, 4)).astype(np.float32), channels)
    assert learned.shape == (2, 4, 4, 3)


def test_bev_images_only_where_recorded(tmp_path, make_trace):
    trace = make_trace()
    trace.bev_mask = np.arange(STEPS) % 4 == 0
    with Recorder(tmp_path / "sim.rrd", "sim-2", "sim") as rec:
        log_rollout(rec, trace)
    e = summary(tmp_path / "sim.rrd")["entities"]
    for b in ("reference", "warped"):
        assert e[f"bev/c0/0/{b}"]["rows"] == int(trace.bev_mask.sum())
    assert e["sim/c0/0/ego"]["rows"] == STEPS


def test_bev_images_are_placed_in_metres(tmp_path, make_trace):
    trace = make_trace()
    with Recorder(tmp_path / "m.rrd", "m", "sim") as rec:
        log_rollout(rec, trace)
    cfg = trace.bev_config
    found = {}
    for ch in RrdReader(tmp_path / "m.rrd").stream().to_chunks():
        if ch.entity_path.lstrip("/") == "bev/c0/0/reference" and ch.is_static:
            batch = ch.to_record_batch()
            for n in batch.schema.names:
                for key in ("scale", "translation"):
                    if n.endswith(f":{key}"):
                        found[key] = np.asarray(batch.column(n).to_pylist()[0]).reshape(-1)
    assert np.allclose(found["scale"][:2], cfg.resolution_m)
    # the ego's pixel lands on the origin: px * res + translation = 0
    assert np.allclose(np.array([cfg.ego_col_px, cfg.ego_row_px]) * cfg.resolution_m + found["translation"][:2], 0)
