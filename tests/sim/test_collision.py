import cv2
import numpy as np

from rad2cli.sim.collision import _sat_overlap, at_fault, boxes_overlap, ego_collisions, project_ego_boxes, time_to_collision


def test_overlap_known_cases():
    a = np.array([0.0, 0.0, 0.0, 4.0, 2.0])
    cases = [
        ([0.0, 0.0, 0.0, 4.0, 2.0], True),  # identical
        ([3.9, 0.0, 0.0, 4.0, 2.0], True),  # nose to tail, 0.1 m overlap
        ([4.1, 0.0, 0.0, 4.0, 2.0], False),
        ([0.0, 2.0, 0.0, 4.0, 2.0], True),  # touching side by side
        ([0.0, 2.05, 0.0, 4.0, 2.0], False),
        # a diamond whose bounding box overlaps a's corner but whose edges don't
        ([2.0 + 0.8, 1.0 + 0.8, np.pi / 4, 2.0, 2.0], False),
        ([2.0 + 0.6, 1.0 + 0.6, np.pi / 4, 2.0, 2.0], True),
        ([0.0, 0.0, np.pi / 2, 10.0, 0.5], True),  # crossing, no corner inside the other
    ]
    b = np.array([c for c, _ in cases])
    np.testing.assert_array_equal(boxes_overlap(a, b), [e for _, e in cases])
    np.testing.assert_array_equal(boxes_overlap(b, a), [e for _, e in cases])


def test_overlap_matches_polygon_intersection():
    rng = np.random.default_rng(0)
    n = 3000
    box = lambda: np.stack([rng.uniform(0, 8, n), rng.uniform(0, 8, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(0.5, 6, n), rng.uniform(0.5, 3, n)], -1)  # noqa: E731
    a, b = box(), box()
    got = boxes_overlap(a, b)
    want = []
    for p, q in zip(a, b):
        r1 = ((p[0], p[1]), (p[3], p[4]), np.degrees(p[2]))
        r2 = ((q[0], q[1]), (q[3], q[4]), np.degrees(q[2]))
        want.append(cv2.rotatedRectangleIntersection(r1, r2)[0] != cv2.INTERSECT_NONE)
    assert 0.2 < got.mean() < 0.8
    np.testing.assert_array_equal(got, want)


def test_prefilter_path_is_exact_and_broadcasts():
    rng = np.random.default_rng(1)
    ego = np.stack([rng.uniform(0, 40, 16), rng.uniform(0, 40, 16), rng.uniform(-3, 3, 16), np.full(16, 4.8), np.full(16, 2.0)], -1)
    ag = np.stack([rng.uniform(0, 40, (16, 700)), rng.uniform(0, 40, (16, 700)), rng.uniform(-3, 3, (16, 700)),
                   rng.uniform(0.5, 12, (16, 700)), rng.uniform(0.5, 3, (16, 700))], -1)
    got = boxes_overlap(ego[:, None], ag)  # 11200 pairs: filtered path
    assert got.shape == (16, 700) and got.any()
    np.testing.assert_array_equal(got, _sat_overlap(ego[:, None], ag))


def test_ego_collisions_respects_validity():
    ego = np.array([[0.0, 0.0, 0.0, 4.0, 2.0]])
    ag = np.array([[[1.0, 0.0, 0.0, 4.0, 2.0], [1.0, 0.0, 0.0, 4.0, 2.0], [20.0, 0.0, 0.0, 4.0, 2.0]]])
    np.testing.assert_array_equal(ego_collisions(ego, ag, np.array([[True, False, True]])), [[True, False, False]])


def test_at_fault_rules():
    # ego at origin heading +x; agents: rear-ender, car ahead, ego stopped case, side-swiped car behind
    ego = np.array([[0.0, 0.0, 0.0, 5.0]] * 3 + [[0.0, 0.0, 0.0, 0.2]])
    boxes = np.array([
        [[-4.0, 0.0, 0.0, 4.5, 2.0]],  # behind the rear axle, faster: hit from behind
        [[4.0, 0.0, 0.0, 4.5, 2.0]],  # ahead: ego drove into it
        [[-4.0, 1.5, 0.0, 4.5, 2.0]],  # behind but slower than the ego: ego cut into it
        [[4.0, 0.0, np.pi, 4.5, 2.0]],  # ego stopped, agent drives into it
    ])
    vel = np.array([[[9.0, 0.0]], [[2.0, 0.0]], [[2.0, 0.0]], [[-5.0, 0.0]]])
    col = np.ones((4, 1), bool)
    np.testing.assert_array_equal(at_fault(ego, boxes, vel, col)[:, 0], [False, True, True, False])
    assert not at_fault(ego, boxes, vel, ~col).any()


def _constant_velocity_future(x, y, yaw, vx, vy, size, K=31, dt=0.1):
    t = dt * np.arange(K)
    return np.stack([x + vx * t, y + vy * t, np.full(K, yaw), np.full(K, size[0]), np.full(K, size[1])], -1)


def test_ttc_head_on_and_static_and_parallel():
    ego = np.array([[0.0, 0.0, 0.0, 10.0]] * 3)
    size = np.array([[4.0, 2.0]] * 3)
    fut = np.stack([
        _constant_velocity_future(30.0, 0.0, np.pi, -10.0, 0.0, (4.0, 2.0)),  # head-on: gap 26 m at 20 m/s
        _constant_velocity_future(20.0, 0.0, 0.0, 0.0, 0.0, (4.0, 2.0)),  # parked ahead: gap 16 m at 10 m/s
        _constant_velocity_future(0.0, 3.5, 0.0, 10.0, 0.0, (4.0, 2.0)),  # next lane, same speed
    ])[:, None]
    ttc = time_to_collision(ego, np.zeros(3), size, fut, np.ones(fut.shape[:3], bool))
    assert abs(ttc[0] - 26.0 / 20.0) <= 0.1 + 1e-9
    assert abs(ttc[1] - 16.0 / 10.0) <= 0.1 + 1e-9
    assert ttc[2] == 3.0
    # invalid (e.g. past the log) agents are ignored; a current overlap is 0
    assert time_to_collision(ego[:1], np.zeros(1), size[:1], fut[:1], np.zeros((1, 1, 31), bool))[0] == 3.0
    here = _constant_velocity_future(1.0, 0.0, 0.0, 10.0, 0.0, (4.0, 2.0))[None, None]
    assert time_to_collision(ego[:1], np.zeros(1), size[:1], here, np.ones((1, 1, 31), bool))[0] == 0.0


def test_ttc_curving_ego():
    v, w = 10.0, 0.5  # radius 20 m
    R = v / w
    ang = 1.0  # obstacle on the arc, 2 s of driving away
    obs = _constant_velocity_future(R * np.sin(ang), R * (1 - np.cos(ang)), ang, 0.0, 0.0, (4.0, 2.0))[None, None]
    ego = np.array([[0.0, 0.0, 0.0, v]])
    size = np.array([[4.0, 2.0]])
    valid = np.ones((1, 1, 31), bool)
    ttc = time_to_collision(ego, np.array([w]), size, obs, valid)[0]
    assert 2.0 - 0.4 - 0.1 <= ttc <= 2.0 - 0.4 + 0.1  # centres 4 m apart along the arc
    assert time_to_collision(ego, np.zeros(1), size, obs, valid)[0] == 3.0  # straight ego misses it
    # the projected boxes lie on the circle of radius R
    boxes = project_ego_boxes(ego, np.array([w]), size, 31)
    np.testing.assert_allclose(np.hypot(boxes[0, :, 0], boxes[0, :, 1] - R), R, atol=1e-9)
    np.testing.assert_allclose(boxes[0, :, 2], w * 0.1 * np.arange(31), atol=1e-12)


def test_nan_boxes_never_overlap():
    a = np.array([0.0, 0.0, 0.0, 4.0, 2.0])
    b = np.tile(a, (5000, 1))
    b[::2] = np.nan  # padding
    got = boxes_overlap(a, b)  # filtered path
    np.testing.assert_array_equal(got, np.arange(5000) % 2 == 1)
    np.testing.assert_array_equal(boxes_overlap(a, b[:10]), np.arange(10) % 2 == 1)  # direct path


def test_ttc_equals_first_overlap_of_the_definition():
    """time_to_collision's candidate filter gives the definition's answer: the first step at
    which the projected ego box overlaps a valid agent box (NaN padding never does)."""
    rng = np.random.default_rng(4)
    B, N, K = 16, 12, 31
    ego = np.stack([rng.uniform(0, 20, B), rng.uniform(0, 20, B), rng.uniform(-3, 3, B), rng.uniform(0, 15, B)], -1)
    fut = np.stack([rng.uniform(0, 40, (B, N, K)), rng.uniform(0, 40, (B, N, K)), rng.uniform(-3, 3, (B, N, K)),
                    rng.uniform(0.5, 6, (B, N, K)), rng.uniform(0.5, 2.5, (B, N, K))], -1)
    fut[rng.random((B, N, K)) < 0.1] = np.nan
    valid = rng.random((B, N, K)) < 0.8
    yaw_rate, size = rng.normal(0, 0.3, B), np.tile([4.5, 2.0], (B, 1))
    boxes = project_ego_boxes(ego, yaw_rate, size, K)
    hit = (boxes_overlap(boxes[:, None], fut) & valid).any(1)
    expect = np.where(hit.any(1), np.argmax(hit, 1) * 0.1, 3.0)
    ttc = time_to_collision(ego, yaw_rate, size, fut, valid)
    np.testing.assert_allclose(ttc, expect, atol=1e-9)
    assert 0 < (ttc < 3.0).sum() < B  # the case has both answers


def test_ttc_of_a_subset_ignores_a_follower_closing_in():
    """A follower at 15 m/s 12 m behind an ego at 10 m/s and a parked car 30 m ahead: the
    TTC to all agents is the follower's (gap 8 m at 5 m/s → 1.6 s), the TTC to the agents
    ahead of the rear axle the parked car's (gap 26 m at 10 m/s → 2.6 s)."""
    from rad2cli.sim.collision import ahead_of_rear_axle

    ego = np.array([[0.0, 0.0, 0.0, 10.0]])
    fut = np.stack([_constant_velocity_future(-12.0, 0.0, 0.0, 15.0, 0.0, (4.0, 2.0)),
                    _constant_velocity_future(30.0, 0.0, 0.0, 0.0, 0.0, (4.0, 2.0))])[None]
    front = ahead_of_rear_axle(ego, fut[:, :, 0, :2])
    assert front.tolist() == [[False, True]]
    ttc, ttc_front = time_to_collision(ego, np.zeros(1), np.array([[4.0, 2.0]]), fut, np.ones((1, 2, 31), bool),
                                       subset=front)
    assert abs(ttc[0] - 1.6) <= 0.1 + 1e-9 and abs(ttc_front[0] - 2.6) <= 0.1 + 1e-9
    # the subset answer is the answer for those agents alone
    alone = time_to_collision(ego, np.zeros(1), np.array([[4.0, 2.0]]), fut[:, 1:], np.ones((1, 1, 31), bool))
    assert ttc_front[0] == alone[0]


def test_ttc_and_subset_ttc_equal_the_definition_with_a_longer_future():
    """The compiled search stops early per environment; with a random agent subset and
    agent futures longer than the look-ahead, both answers are still the definition's."""
    rng = np.random.default_rng(7)
    B, N, K = 40, 9, 45  # K > 31 look-ahead steps: only the first 31 count
    ego = np.stack([rng.uniform(0, 20, B), rng.uniform(0, 20, B), rng.uniform(-3, 3, B), rng.uniform(0, 15, B)], -1)
    fut = np.stack([rng.uniform(0, 40, (B, N, K)), rng.uniform(0, 40, (B, N, K)), rng.uniform(-3, 3, (B, N, K)),
                    rng.uniform(0.5, 6, (B, N, K)), rng.uniform(0.5, 2.5, (B, N, K))], -1)
    valid = rng.random((B, N, K)) < 0.7
    subset = rng.random((B, N)) < 0.4
    yaw_rate, size = rng.normal(0, 0.3, B), np.tile([4.5, 2.0], (B, 1))
    boxes = project_ego_boxes(ego, yaw_rate, size, 31)
    pair = boxes_overlap(boxes[:, None], fut[:, :, :31]) & valid[:, :, :31]  # (B, N, 31)

    def first(hit):
        return np.where(hit.any(1), np.argmax(hit, 1) * 0.1, 3.0)

    ttc, ttc_sub = time_to_collision(ego, yaw_rate, size, fut, valid, subset=subset)
    np.testing.assert_allclose(ttc, first(pair.any(1)), atol=1e-9)
    np.testing.assert_allclose(ttc_sub, first((pair & subset[:, :, None]).any(1)), atol=1e-9)
    assert 0 < (ttc < ttc_sub).sum() and 0 < (ttc_sub < 3.0).sum() < B  # the subset answer is often later
