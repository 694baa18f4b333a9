"""The simulator's fidelity fixes (issue 8): rewards over t ≥ 1, asynchronous termination,
reactive agents, the decision log and re-observation, batching-independent results."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from rad2cli.errors import Rad2InputError
from rad2cli.sim.env import EnvConfig, RolloutResult, observe_at
from rad2cli.sim.planners import make_planner
from rad2cli.sim.rewards import rollout_rewards
from rad2cli.sim.rollout import run_closed_loop
from rad2cli.sim.scene import pack_scenes


def _result(ttc, start=0):
    """A hand-made rollout record of B rollouts over T steps, ended at the last non-NaN step."""
    ttc = np.asarray(ttc, float)
    B, T = ttc.shape
    last = np.array([np.flatnonzero(~np.isnan(r)).max() for r in ttc])
    steps = np.arange(T)[None]
    mask = (steps > start) & (steps <= last[:, None])
    z = np.zeros(B)
    return RolloutResult(scene_idx=np.arange(B), steps=last - start, collided=z.astype(bool), at_fault=z.astype(bool),
                         collision_step=np.full(B, -1), off_road=z.astype(bool), min_ttc=z, ttc=ttc,
                         progress=np.full(B, 20.0), expert_progress=np.full(B, 20.0), decisions=z.astype(int),
                         start=np.full(B, start), t_max_s=3.0, step_mask=mask)


def test_r_coll_ignores_the_logged_initial_state():
    # both rollouts start in the same risky logged state (TTC 0.5 s at t = 0); the first
    # then drives safely, the second gets to 2 s. Including t = 0 gave both -2.5.
    res = _result([[0.5, 3.0, 3.0, 3.0], [0.5, 3.0, 2.0, 3.0]])
    rw = rollout_rewards(res)
    np.testing.assert_allclose(rw["r_coll"], [0.0, -1.0])
    assert rw["total"].std() > 0  # the group's rewards now differ
    np.testing.assert_allclose(rw["rho"], [1.0, 1.0])
    np.testing.assert_allclose(rw["r_eff"], [0.95, 0.95])


def test_rollout_record_masks_the_start_step(clip_factory):
    scene = pack_scenes([clip_factory("free"), clip_factory("stopped", lead_gap=45, lead_speed=0.0)])
    res, _ = run_closed_loop(scene, make_planner("constant_velocity"), EnvConfig())
    assert not res.step_mask[:, 0].any() and np.isfinite(res.ttc[:, 0]).all()
    assert res.step_mask.sum(1).tolist() == res.steps.tolist()
    # per-step series are consistent with the outcome
    assert res.step_collided[1, res.collision_step[1]] and res.step_collided[1].sum() == 1
    np.testing.assert_allclose(res.step_progress[0, res.steps[0]], res.progress[0])
    masked = np.where(res.step_mask, res.ttc, np.inf).min(1)
    np.testing.assert_allclose(res.min_ttc, np.where(res.collided, 0.0, masked))


def _braking_lead(clip_factory, steps=101):
    """Ego at 10 m/s; a lead 30 m ahead at 10 m/s brakes at 8 m/s² from t = 1 s to a stop."""
    c = clip_factory("brake", steps=steps, lead_gap=30.0, lead_speed=10.0)
    t = np.arange(steps) * 0.1
    tb = np.clip(t - 1.0, 0.0, 10.0 / 8.0)
    v = np.where(t < 1.0, 10.0, np.maximum(10.0 - 8.0 * (t - 1.0), 0.0))
    x, vx = c.x.copy(), c.vx.copy()
    x[1] = 30.0 + 10.0 * np.minimum(t, 1.0) + 10.0 * tb - 4.0 * tb**2
    vx[1] = v
    return replace(c, x=x, vx=vx)


def test_asynchronous_termination_replans_before_the_latched_interval_ends(clip_factory):
    scene = pack_scenes([_braking_lead(clip_factory)])
    pdm = make_planner("pdm")
    latched, _ = run_closed_loop(scene, pdm, EnvConfig(h_reuse=40))
    assert latched.collided[0]  # 4 s of a cruise plan runs into the stopped lead
    res, _ = run_closed_loop(scene, pdm, EnvConfig(h_reuse=40, replan_ttc_s=1.5))
    assert not res.collided[0]
    assert res.replans[0] >= 1 and res.decisions[0] > latched.decisions[0]
    log = res.decision_log
    assert log.early.sum() == res.replans[0]  # early decisions are decisions like any other
    assert len(log) == res.decisions[0]
    assert np.all(np.diff(log.step[log.early]) >= 1)
    with pytest.raises(Rad2InputError, match="replan"):
        EnvConfig(replan_ttc_s=5.0)


class _Brake:
    """Stops at 4 m/s² from the current speed: a braking ego."""

    name = "brake"
    needs_observation = False

    def plan(self, obs, env, idx, rngs=None):
        v = env.state[idx, 3][:, None]
        t = env.cfg.plan.waypoint_dt_s * np.arange(1, env.cfg.plan.num_waypoints + 1)[None]
        ts = np.minimum(t, v / 4.0)
        traj = np.zeros((len(idx), t.shape[1], 2))
        traj[..., 0] = v * ts - 2.0 * ts**2
        return traj[:, None], np.ones((len(idx), 1))


def test_a_follower_that_rear_ends_a_braking_ego_in_log_mode_brakes_in_idm_mode(clip_factory):
    c = clip_factory("follow", lead_gap=-15.0, lead_speed=10.0)  # track "lead" is 15 m behind
    scene = pack_scenes([c])
    logged, _ = run_closed_loop(scene, _Brake(), EnvConfig())
    assert logged.collided[0] and not logged.at_fault[0]
    res, _ = run_closed_loop(scene, _Brake(), EnvConfig(agents="idm"))
    assert not res.collided[0]
    assert res.progress[0] < 20.0  # the ego did stop


def test_idm_agents_replay_the_log_when_nothing_differs(clip_factory):
    from rad2cli.sim.env import BEVWarpEnv

    scene = pack_scenes([clip_factory("same", lead_gap=30.0, lead_speed=8.0)])
    env = BEVWarpEnv(scene, [0], EnvConfig(agents="idm"))
    lp = make_planner("log_replay")
    while not env.done.all():
        idx = env.plan_indices()
        if len(idx):
            cand, _ = lp.plan(None, env, idx)
            env.commit(idx, cand[:, 0])
        env.advance()
    T = int(env.t[0])
    np.testing.assert_allclose(env.agents.pose[0, :, :T + 1], scene.agent_pose[0, :, :T + 1], atol=1e-9)


class _Recording:
    """Needs observations; keeps a copy of each one it is given; drives straight ahead."""

    name = "recording"
    needs_observation = True

    def __init__(self):
        self.seen = []

    def plan(self, obs, env, idx, rngs=None):
        self.seen.append(obs)
        cv = make_planner("constant_velocity").plan(None, env, idx)[0]
        cand = np.concatenate([cv, cv * 0.8], 1)
        return cand, np.array([rng.random(2) for rng in rngs])


def test_decision_log_reobserves_bit_for_bit(clip_factory):
    from rad2cli.sim.bev import RasterProvider
    from rad2cli.sim.types import Observation

    scene = pack_scenes([clip_factory("a"), clip_factory("b", lead_gap=20.0, lead_speed=5.0)])
    cfg = EnvConfig()
    planner = _Recording()
    provider = RasterProvider(cfg.bev)
    res, _ = run_closed_loop(scene, planner, cfg, select="softmax", provider=provider, seed=3)
    log = res.decision_log
    assert len(log) == res.decisions.sum() and log.candidates.shape == (len(log), 2, 8, 2)
    np.testing.assert_allclose(log.chosen_score, log.scores[np.arange(len(log)), log.chosen])
    assert np.all((log.prob > 0) & (log.prob <= 1))
    seen = Observation.cat(planner.seen)
    again = observe_at(scene, RasterProvider(cfg.bev), log.scene_idx, log.step, log.pose, log.motion, cfg.obs)
    for k in Observation.__dataclass_fields__:
        assert torch.equal(getattr(seen, k), getattr(again, k)), k


def test_results_do_not_depend_on_batching():
    from rad2cli.data.sources.synthetic import generate
    from rad2cli.engine.closed_loop import closed_loop

    clips = list(generate(6, seed=2))
    planners = lambda: [(make_planner("pdm"), "uniform", False)]  # noqa: E731  (random choices exercise the seeds)
    a, _, _ = closed_loop(clips, planners(), EnvConfig(), seed=4, batch=4, rollouts=2)
    b, _, _ = closed_loop(clips, planners(), EnvConfig(), seed=4, batch=12, rollouts=2)
    assert len(a) == 12
    cols = [c for c in a.columns if c != "env"]
    import pandas as pd

    pd.testing.assert_frame_equal(a[cols].reset_index(drop=True), b[cols].reset_index(drop=True))
    c, _, _ = closed_loop(clips, planners(), EnvConfig(), seed=5, batch=12, rollouts=2)
    assert not c[cols].equals(b[cols])  # the seed does matter


def test_front_ttc_is_recorded_beside_the_metric_ttc_without_changing_it(clip_factory):
    scene = pack_scenes([clip_factory("free"), clip_factory("stopped", lead_gap=45, lead_speed=0.0)])
    plain, _ = run_closed_loop(scene, make_planner("constant_velocity"), EnvConfig())
    both, _ = run_closed_loop(scene, make_planner("constant_velocity"), EnvConfig(ttc_front=True))
    assert plain.ttc_front is None
    np.testing.assert_array_equal(plain.ttc, both.ttc)
    seen = ~np.isnan(both.ttc)
    assert (~np.isnan(both.ttc_front) == seen).all()
    assert (both.ttc_front[seen] >= both.ttc[seen]).all()  # fewer agents: never an earlier conflict
    assert both.ttc_front[1][seen[1]].min() < 3.0  # the stopped lead ahead is in front
