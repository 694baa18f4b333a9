"""Counterfactual branches (``credit=branch``) on hand-built clips with known outcomes."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.rl.branch import (branch_advantages, branch_rewards, group_advantages, group_masses, pick_branches,
                               proximal_terms)
from rad2cli.rl.config import RLConfig
from rad2cli.sim.env import EnvConfig
from rad2cli.sim.planners import make_planner
from rad2cli.sim.rollout import run_closed_loop
from rad2cli.sim.scene import pack_scenes


@pytest.fixture
def scene(clip_factory):
    return pack_scenes([clip_factory("free", lead_gap=60, lead_speed=10.0),
                        clip_factory("stopped", lead_gap=45, lead_speed=0.0)])


def _plans(v0: float, accel: float, Tp: int = 8, dt: float = 0.5) -> np.ndarray:
    """(Tp, 2) waypoints straight ahead (ego frame) at constant acceleration, stopping at 0."""
    t = dt * np.arange(1, Tp + 1)
    t_stop = v0 / -accel if accel < 0 else np.inf
    tt = np.minimum(t, t_stop)
    return np.stack([v0 * tt + 0.5 * accel * tt ** 2, np.zeros(Tp)], -1)


def test_pick_branches_puts_the_choice_first_and_never_repeats():
    rng = np.random.default_rng(0)
    chosen = np.array([0, 5, 3, 7, 2, 2])
    rows, cand = pick_branches(rng, chosen, num_candidates=8, n=4, group=5)
    assert rows.tolist() == sorted(rows.tolist()) and len(set(rows.tolist())) == 4
    assert cand.shape == (4, 5)
    np.testing.assert_array_equal(cand[:, 0], chosen[rows])
    assert all(len(set(r)) == 5 for r in cand.tolist()) and cand.min() >= 0 and cand.max() < 8
    rows, cand = pick_branches(rng, chosen, num_candidates=8, n=100, group=8)  # all decisions, all M
    assert rows.tolist() == list(range(6))
    assert all(sorted(r) == list(range(8)) for r in cand.tolist())


def test_branch_advantages_by_hand():
    r = np.array([[-3.0, 0.0, 0.0, -1.0],  # safety: the choice collides, two of three rivals do not
                  [0.0, 0.0, 0.0, 0.0],  # safety: nothing to learn
                  [0.5, 1.0, 0.5, 0.0]])  # efficiency
    adv, informative = branch_advantages(r, np.array([0, 0, 1]))
    s_safe = r[:2].std()
    s_eff = r[2].std()
    np.testing.assert_allclose(adv, [(-3.0 + 1.0) / s_safe, 0.0, (0.5 - 0.5) / s_eff])
    assert informative.tolist() == [True, False, True]
    adv, _ = branch_advantages(np.array([[1.0, 1.0]]), np.array([1]))  # constant everywhere: scale 1, A = 0
    assert adv.tolist() == [0.0]


def test_group_masses_by_hand():
    """M = 5, K = 3: the chosen keeps its π_old, each of the two uniform draws from the
    four others stands for (M − 1)/(K − 1) = 2 of them; each row then sums to 1."""
    old = np.array([[0.5, 0.1, 0.05], [0.2, 0.2, 0.2]])
    raw = np.array([[0.5, 0.2, 0.1], [0.2, 0.4, 0.4]])
    np.testing.assert_allclose(group_masses(old, 5), raw / raw.sum(1, keepdims=True))
    full = np.array([[0.4, 0.3, 0.2, 0.1]])  # K = M: the masses are the behaviour policy itself
    np.testing.assert_allclose(group_masses(full, 4), full)
    np.testing.assert_allclose(group_masses(np.zeros((1, 2)), 4), [[0.5, 0.5]])  # no mass: spread evenly


def test_group_advantages_by_hand():
    r = np.array([[-3.0, 0.0, 0.0],  # safety: the choice collides
                  [0.0, 0.0, 0.0],  # safety: nothing to learn
                  [0.5, 1.0, 0.0]])  # efficiency
    mass = np.array([[0.5, 0.25, 0.25], [0.2, 0.4, 0.4], [0.8, 0.1, 0.1]])
    adv, informative = group_advantages(r, mass, np.array([0, 0, 1]))
    s_safe, s_eff = r[:2].std(), r[2].std()
    np.testing.assert_allclose(adv, [[(-3.0 + 1.5) / s_safe, 1.5 / s_safe, 1.5 / s_safe], [0.0, 0.0, 0.0],
                                     [(0.5 - 0.5) / s_eff, 0.5 / s_eff, -0.5 / s_eff]])
    assert informative.tolist() == [True, False, True]
    assert np.allclose((mass * adv).sum(1), 0.0)  # the state's value under the behaviour policy is removed


def test_proximal_terms_recentre_the_stored_advantages_exactly():
    """Advantages stored under the behaviour masses, re-centred on a proximal policy's,
    equal those computed afresh from the rewards under the proximal masses."""
    r = np.array([[-3.0, 0.0, -1.0], [0.5, 1.0, 0.0], [0.0, 0.0, 0.0]])
    objective = np.array([0, 1, 0])
    behaviour = np.array([[0.6, 0.05, 0.1], [0.2, 0.3, 0.1], [0.3, 0.3, 0.3]])
    prox = np.array([[0.1, 0.4, 0.2], [0.5, 0.05, 0.3], [0.2, 0.1, 0.4]])
    stored, _ = group_advantages(r, group_masses(behaviour, 5), objective)
    mass, adv = proximal_terms(prox, stored, 5)
    np.testing.assert_allclose(mass, group_masses(prox, 5))
    np.testing.assert_allclose(adv, group_advantages(r, mass, objective)[0], atol=1e-12)
    np.testing.assert_allclose((mass * adv).sum(1), 0.0, atol=1e-12)
    assert np.all(adv[2] == 0.0)  # an uninformative decision stays silent


def test_branches_score_a_crash_below_a_stop(scene):
    """From x = 10 m at 10 m/s (the log at step 10) a stopped car's rear is 30.5 m ahead of
    the ego's front: holding 10 m/s hits it after about 3.05 s, inside the 4 s branch
    (r_coll = −T_max); braking at 2.5 m/s² stops 10.5 m short of it, and the worst TTC on
    the way, gap / v = 10.5 / v + v / 5 ≥ 2.9 s, costs at most about 0.1 s of margin."""
    step = np.array([10])
    pose = scene.ego_log[[1], 10]
    motion = np.array([[10.0, 0.0, 0.0]])
    plans = np.stack([_plans(10.0, 0.0), _plans(10.0, -2.5)])[None]  # (1, 2, Tp, 2)
    cfg = RLConfig(branch_steps=40)
    r, steps = branch_rewards(scene, EnvConfig(), [1], step, pose, motion, plans, np.array([True]), cfg)
    assert r[0, 0] == -3.0
    assert -0.3 < r[0, 1] <= 0.0
    assert 28 <= steps - 40 <= 34  # the braking branch runs its 40 steps, the crash ends at contact
    adv, informative = branch_advantages(r, np.array([0]))
    assert informative[0] and adv[0] < 0
    # on the free road both branches keep their margin: no signal
    r, _ = branch_rewards(scene, EnvConfig(), [0], step, scene.ego_log[[0], 10], motion, plans, np.array([True]), cfg)
    assert r.tolist() == [[0.0, 0.0]]


def test_a_branch_from_a_recorded_state_replays_the_rollout(scene):
    """Branching a constant-velocity rollout's second decision on the plan it chose gives
    back the rollout's next interval, step for step (log agents; the interval's controls
    are the rollout's, as CV asks for none)."""
    h = 10
    res, _ = run_closed_loop(scene, make_planner("constant_velocity"), EnvConfig(h_reuse=h), scene_idx=[1])
    log = res.decision_log
    i = int(np.flatnonzero(log.step == h)[0])
    plan = log.candidates[i, log.chosen[i]][None, None].astype(np.float64)
    from rad2cli.sim.env import BEVWarpEnv

    cfg = EnvConfig(h_reuse=h, max_steps=h)
    env = BEVWarpEnv(scene, [1], cfg, start_step=h, ego_pose=log.pose[[i]], ego_motion=log.motion[[i]])
    env.commit([0], plan[0])
    while not env.done.all():
        env.advance()
    branch = env.result()
    sl = slice(h + 1, 2 * h + 1)
    np.testing.assert_allclose(branch.step_state[0, sl], res.step_state[0, sl], atol=1e-6)
    np.testing.assert_allclose(branch.ttc[0, sl], res.ttc[0, sl], atol=1e-6)
    r, _ = branch_rewards(scene, EnvConfig(), [1], [h], log.pose[[i]], log.motion[[i]], plan, np.array([True]),
                          RLConfig(branch_steps=h))
    want = min(float(np.nanmin(res.ttc[0, sl])), 3.0) - 3.0
    assert r[0, 0] == pytest.approx(want, abs=1e-6)
