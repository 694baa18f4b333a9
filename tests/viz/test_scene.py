"""The follow-ego view: a per-step transform whose frame is the ego's (heading up), read back with Rerun's reader."""

from __future__ import annotations

import dataclasses

import numpy as np
from blueprints import blueprint_display_names
from rerun.chunk import RrdReader

from rad2cli.viz.recording import Recorder
from rad2cli.viz.scene import EGO_VIEW_BOUNDS, ego_view_transforms, log_rollout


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
