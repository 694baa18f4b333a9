"""Vector observations: known answers for frames, ordering, padding, history, route, future."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rad2cli.geometry import to_local
from rad2cli.sim.observation import build_observation, logged_future
from rad2cli.sim.types import AGENT_FEATURES, AGENT_KINDS, MAP_TOKEN_KINDS, Observation, ObsConfig, PlanConfig

F = {f: i for i, f in enumerate(AGENT_FEATURES)}
LEAD = 0  # packed agent index of "lead" (ego excluded)


def _obs(scene, scene_idx, step, pose, cfg=ObsConfig()) -> Observation:
    B = len(scene_idx)
    return build_observation(scene, np.array(scene_idx), np.array(step), np.asarray(pose, float),
                             np.zeros((B, 3)), np.zeros((B, 2, 4, 4), np.float32), cfg)


def _find(obs: Observation, b: int, xy, tol=1e-6) -> int:
    """Row of the agent whose current position is xy."""
    cur = obs.agents[b, :, -1, :2].numpy()
    d = np.linalg.norm(cur - np.asarray(xy), axis=-1)
    d[~obs.agent_mask[b, :, -1].numpy()] = np.inf
    i = int(np.argmin(d))
    assert d[i] < tol, (xy, cur[obs.agent_mask[b, :, -1].numpy()])
    return i


def test_agent_ahead_and_rotated(road_scene):
    step = 20  # lead at world (41, 0) moving +x at 8 m/s
    poses = [[31.0, 0.0, 0.0], [31.0, 0.0, np.pi / 2], [41.0, -10.0, np.pi / 2]]
    obs = _obs(road_scene, [0, 0, 0], [step] * 3, poses)
    assert obs.agents.shape == (3, 16, 11, 8) and obs.agents.dtype == torch.float32
    i = _find(obs, 0, (10.0, 0.0))
    a = obs.agents[0, i, -1]
    assert a[F["cos_yaw"]] == pytest.approx(1.0) and a[F["vx"]] == pytest.approx(8.0) and a[F["vy"]] == 0
    assert (a[F["length"]], a[F["width"]]) == (pytest.approx(4.5), pytest.approx(1.8))
    assert AGENT_KINDS[int(obs.agent_kind[0, i])] == "vehicle"
    # Ego turned to face +y: the lead is 10 m to the right, heading -90°, moving -y in the ego frame.
    i = _find(obs, 1, (0.0, -10.0))
    a = obs.agents[1, i, -1]
    assert a[F["sin_yaw"]] == pytest.approx(-1.0) and a[F["vy"]] == pytest.approx(-8.0)
    assert abs(float(a[F["vx"]])) < 1e-5
    _find(obs, 2, (10.0, 0.0), tol=1e-5)  # ego 10 m to the lead's -y, facing it


def test_agents_nearest_first_and_padding(road_scene):
    obs = _obs(road_scene, [0], [20], road_scene.ego_log[0, 20][None])
    mask_now = obs.agent_mask[0, :, -1].numpy()
    n = int(road_scene.agent_valid[0, :, 20].sum())
    assert mask_now[:n].all() and not mask_now[n:].any()  # 6 agents, 16 slots
    d = np.linalg.norm(obs.agents[0, :n, -1, :2].numpy(), axis=-1)
    assert np.all(np.diff(d) >= 0)
    assert not obs.agent_mask[0, n:].any() and (obs.agents[0, n:] == 0).all() and (obs.agent_kind[0, n:] == 0).all()
    # Keep only the 2 nearest: same first two rows.
    few = _obs(road_scene, [0], [20], road_scene.ego_log[0, 20][None], ObsConfig(num_agents=2))
    np.testing.assert_allclose(few.agents[0].numpy(), obs.agents[0, :2].numpy())
    # Range filter: nothing within 1 m.
    none = _obs(road_scene, [0], [20], [[500.0, 500.0, 0.0]])
    assert not none.agent_mask.any()


def test_history_mask_and_values(road_scene):
    ego = road_scene.ego_log[0, 3]
    obs = _obs(road_scene, [0], [3], ego[None])  # history steps -7..3
    i = _find(obs, 0, (25.0 + 2.4 - 3.0, 0.0), tol=1e-5)  # lead: x = 25 + 8 t, ego x = 10 t
    m = obs.agent_mask[0, i].numpy()
    assert not m[:7].any() and m[7:].all()
    hx = obs.agents[0, i, 7:, F["x"]].numpy()
    np.testing.assert_allclose(hx, 25.0 + 0.8 * np.arange(4) - 3.0, atol=1e-5)  # past positions in today's frame
    assert (obs.agents[0, i, :7] == 0).all()
    # Pedestrian valid from step 5: at step 8 its first history steps are masked.
    obs = _obs(road_scene, [0], [8], road_scene.ego_log[0, 8][None])
    ped = [k for k in range(16) if obs.agent_mask[0, k, -1] and AGENT_KINDS[int(obs.agent_kind[0, k])] == "pedestrian"]
    assert len(ped) == 1
    np.testing.assert_array_equal(obs.agent_mask[0, ped[0]].numpy(), np.arange(-2, 9) >= 5)


def test_map_points_exact_in_ego_frame(road_scene):
    pose = np.array([[20.0, 1.0, 0.3], [5.0, -2.0, -1.0]])
    obs = _obs(road_scene, [0, 1], [20, 5], pose)
    assert obs.map_pts.shape == (2, 32, 10, 2) and obs.map_mask.dtype == torch.bool
    for b, s in enumerate((0, 1)):
        world = road_scene.map_pts[s][road_scene.map_mask[s]]  # (E, P, 2)
        local = to_local(world.reshape(1, -1, 2), pose[b][None]).reshape(world.shape)
        dmin = np.linalg.norm(local, axis=-1).min(-1)
        keep = dmin <= 50.0
        n = min(int(keep.sum()), 32)
        assert int(obs.map_mask[b].sum()) == n
        got = obs.map_pts[b, :n].numpy()
        # Every returned piece is one of the packed pieces, exactly transformed, nearest first.
        for k in range(n):
            err = np.abs(local - got[k][None]).max(axis=(1, 2))
            assert err.min() < 1e-4
        gd = np.linalg.norm(got, axis=-1).min(-1)
        assert np.all(np.diff(gd) >= -1e-5) and gd.max() <= 50.0 + 1e-4
        assert {MAP_TOKEN_KINDS[int(k)] for k in obs.map_kind[b, :n]} <= set(MAP_TOKEN_KINDS)
    few = _obs(road_scene, [0], [0], [[0.0, 0.0, 0.0]], ObsConfig(num_map=4, map_range_m=10.0, map_points=5))
    assert few.map_pts.shape == (1, 4, 5, 2)
    far = _obs(road_scene, [0], [0], [[0.0, 100.0, 0.0]], ObsConfig(map_range_m=10.0))
    assert not far.map_mask.any() and (far.map_pts == 0).all()


def test_route_starts_at_ego_and_goes_forward(road_scene):
    # Route runs along y = 0 from x = -35; ego at x = 20, 1 m left of it, yawed 0.1 rad.
    obs = _obs(road_scene, [0, 0], [20, 20], [[20.0, 1.0, 0.1], [290.0, 0.0, 0.0]])
    r, m = obs.route[0].numpy(), obs.route_mask[0].numpy()
    assert m.all() and obs.route.shape == (2, 20, 2)
    world = to_local(r[None].astype(np.float64), np.array([[0.0, 0.0, -0.1]]))[0]  # undo the yaw
    np.testing.assert_allclose(world[:, 0], 2.5 * np.arange(20), atol=1e-5)  # starts at the projection
    np.testing.assert_allclose(world[:, 1], -1.0, atol=1e-5)
    # Near the route's end (x = 300): 4 points (290, 292.5, 295, 297.5, 300 → 5), the rest masked.
    m2 = obs.route_mask[1].numpy()
    assert m2.sum() == 5 and m2[:5].all() and (obs.route[1, 5:] == 0).all()
    np.testing.assert_allclose(obs.route[1, :5, 0].numpy(), [0, 2.5, 5, 7.5, 10], atol=1e-4)


def test_observation_fields_and_batch(road_scene):
    B = 5
    rng = np.random.default_rng(0)
    si = np.array([0, 1, 0, 1, 0])
    st = np.array([0, 39, 59, 12, 30])
    pose = road_scene.ego_log[si, st] + rng.normal(0, 0.5, (B, 3))
    bev = torch.rand(B, 8, 16, 16)
    obs = build_observation(road_scene, si, st, pose, rng.normal(size=(B, 3)), bev, ObsConfig())
    assert obs.batch_size == B and obs.bev.shape == (B, 8, 16, 16)
    one = build_observation(road_scene, si[3:4], st[3:4], pose[3:4], np.zeros((1, 3)), bev[3:4], ObsConfig())
    for k in ("map_pts", "map_mask", "agents", "agent_mask", "route", "route_mask"):
        torch.testing.assert_close(getattr(obs, k)[3:4], getattr(one, k))


def test_logged_future(road_scene):
    step = 15  # 15 + 8·5 = 55 < 60 steps
    wp, mask = logged_future(road_scene, np.array([0, 0, 1]), np.array([step, 54, 10]),
                             road_scene.ego_log[[0, 0, 1], [step, 54, 10]], PlanConfig())
    assert wp.shape == (3, 8, 2) and mask.shape == (3, 8) and mask.dtype == torch.bool
    np.testing.assert_allclose(wp[0, :, 0].numpy(), 5.0 * np.arange(1, 9), atol=1e-5)  # 10 m/s, 0.5 s
    assert mask[0].all() and mask[2].tolist() == [True] * 5 + [False] * 3  # clip 1 has 40 steps
    # Step 54 of 0..59: only 0.5 s of log left; the rest clamp to the last step and are masked.
    assert mask[1, 0] and not mask[1, 1:].any()
    np.testing.assert_allclose(wp[1, :, 0].numpy(), 5.0, atol=1e-5)  # step 59, 0.5 s ahead; then clamped
    # In a rotated frame: the future points to the ego's left.
    wp2, _ = logged_future(road_scene, np.array([0]), np.array([step]), np.array([[15.0, 0.0, -np.pi / 2]]))
    np.testing.assert_allclose(wp2[0, :, 1].numpy(), 5.0 * np.arange(1, 9), atol=1e-5)
    # Fractional spacing interpolates between steps.
    wp3, m3 = logged_future(road_scene, np.array([0]), np.array([0]), road_scene.ego_log[0, :1],
                            PlanConfig(horizon_s=1.0, waypoint_dt_s=0.25))
    np.testing.assert_allclose(wp3[0, :, 0].numpy(), [2.5, 5.0, 7.5, 10.0], atol=1e-5)
    assert m3.all()


def _agent_features_numpy(scene, scene_idx, step, ego_pose, cfg):
    """The agent features as numpy expressions (the definition the compiled pass follows)."""
    from rad2cli.geometry import wrap_angle
    from rad2cli.sim.observation import _nearest

    B, (N, T) = len(scene_idx), scene.agent_pose.shape[1:3]
    now = scene.agent_pose[scene_idx[:, None], np.arange(N)[None], step[:, None]]
    dist = np.hypot(now[..., 0] - ego_pose[:, None, 0], now[..., 1] - ego_pose[:, None, 1])
    dist[~scene.agent_valid[scene_idx[:, None], np.arange(N)[None], step[:, None]] | (dist > cfg.agent_range_m)] = np.inf
    idx, present = _nearest(dist, cfg.num_agents)
    Th = cfg.history_steps
    hs = step[:, None] + np.arange(1 - Th, 1)[None]
    g = (scene_idx[:, None, None], idx[:, :, None], np.clip(hs, 0, T - 1)[:, None, :])
    pose, vel = scene.agent_pose[g], scene.agent_vel[g]
    mask = scene.agent_valid[g] & (hs >= 0)[:, None, :] & present[:, :, None]
    Na = idx.shape[1]
    xy = to_local(pose[..., :2].reshape(B, Na * Th, 2), ego_pose).reshape(B, Na, Th, 2)
    dyaw = wrap_angle(pose[..., 2] - ego_pose[:, None, None, 2])
    c, s = np.cos(ego_pose[:, 2])[:, None, None], np.sin(ego_pose[:, 2])[:, None, None]
    vx, vy = c * vel[..., 0] + s * vel[..., 1], -s * vel[..., 0] + c * vel[..., 1]
    size = np.broadcast_to(np.take_along_axis(scene.agent_size[scene_idx], idx[:, :, None], 1)[:, :, None], (B, Na, Th, 2))
    feats = np.concatenate([xy, np.cos(dyaw)[..., None], np.sin(dyaw)[..., None], vx[..., None], vy[..., None], size],
                           -1) * mask[..., None]
    return feats, mask


def test_agent_features_equal_the_numpy_definition_bit_for_bit():
    """Synthetic clips at random steps (the first steps too, where the history starts
    before the clip) and perturbed poses: the compiled history pass gives numpy's numbers."""
    from rad2cli.data.sources.synthetic import generate
    from rad2cli.sim.observation import agent_features
    from rad2cli.sim.scene import pack_scenes

    scene = pack_scenes(list(generate(6, seed=2)))
    rng = np.random.default_rng(0)
    B = 48
    scene_idx = rng.integers(0, 6, B)
    step = np.where(np.arange(B) < 8, np.arange(B) % 4, rng.integers(0, 90, B))
    ego_pose = scene.ego_log[scene_idx, step] + rng.normal(0, [1.0, 1.0, 0.3], (B, 3))
    cfg = ObsConfig()
    feats, _, mask = agent_features(scene, scene_idx, step, ego_pose, cfg)
    want_feats, want_mask = _agent_features_numpy(scene, scene_idx, step, ego_pose, cfg)
    assert np.array_equal(mask, want_mask) and mask.any() and not mask.all()
    assert np.array_equal(feats.view(np.uint64), want_feats.view(np.uint64))  # signed zeros too
