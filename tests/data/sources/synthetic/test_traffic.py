"""The vectorised Frenet traffic (``synthetic/traffic``), on one straight lane: a free driver
approaches its desired speed from below, a follower stops behind a parked car and a stopped
leader at a positive gap, a red stop line holds traffic while it is active, and a speed script
only ever slows a vehicle."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.data.sources.synthetic.config import SyntheticConfig
from rad2cli.data.sources.synthetic.layouts import open_road
from rad2cli.data.sources.synthetic.scene import Scene
from rad2cli.data.sources.synthetic.traffic import simulate

T = 301  # 30 s


def _scene(speed_limit=15.0) -> Scene:
    lay = open_road(np.random.default_rng(0), length_m=600.0, n_fwd=1, n_onc=0, lane_width_m=3.5,
                    speed_limit_mps=speed_limit, curves=[], parking=False, crosswalk_s=[], spacing_m=1.5)
    return Scene("test", lay, T, 0.1, np.random.default_rng(1), SyntheticConfig())


def _run(sc: Scene):
    veh, keep = sc.vehicle_arrays(set(), 0)
    scr, _ = sc.scripted_arrays(set())
    return veh, simulate(sc.layout.roads, veh, scr, sc.num_steps, sc.dt_s, sc.speed_script(keep), [])


def test_a_free_driver_approaches_its_desired_speed_from_below():
    sc = _scene()
    sc.add_vehicle(sc.ego_driver(15.0, lane_changes=False), 0, 0, s=20.0, v=5.0)
    veh, res = _run(sc)
    v = res.v[:, 0]
    assert res.s.shape == (T, 1) and v[0] == 5.0 and res.s[0, 0] == 20.0
    assert np.all(np.diff(v) >= -1e-9) and v.max() <= veh.v0[0] + 1e-9
    assert v[-1] > 0.95 * veh.v0[0]
    np.testing.assert_allclose(np.diff(res.s[:, 0]), 0.1 * 0.5 * (v[1:] + v[:-1]), rtol=0.05)  # s follows v
    assert np.all(res.lane == 0) and np.allclose(res.d[:, 0], sc.lane_d(0, 0, 20.0))


def test_a_follower_stops_behind_a_parked_car():
    sc = _scene()
    sc.add_vehicle(sc.ego_driver(15.0, lane_changes=False), 0, 0, s=20.0, v=12.0)
    sc.add_static(0, 150.0, sc.lane_d(0, 0, 150.0))
    veh, res = _run(sc)
    front = res.s[:, 0] + veh.length[0] / 2
    rear = 150.0 - sc.scripted[0]["length"] / 2
    assert front.max() < rear  # never reaches it
    assert res.v[-1, 0] < 0.05 and rear - front[-1] > 0.5 * veh.s0[0]  # stands at about its jam distance


def test_a_follower_keeps_behind_a_braking_leader():
    sc = _scene()
    sc.add_vehicle(sc.ego_driver(15.0, lane_changes=False), 0, 0, s=20.0, v=12.0)
    lead = sc.add_vehicle(sc.driver(15.0), 0, 0, s=60.0, v=12.0)
    sc.speed_profile(lead, 50, np.zeros(T), decel=4.0, accel=1.0)  # brakes to a stop from 5 s
    veh, res = _run(sc)
    gap = (res.s[:, 1] - veh.length[1] / 2) - (res.s[:, 0] + veh.length[0] / 2)
    assert gap.min() > 0.5 and res.v[-1, 1] < 0.05 and res.v[-1, 0] < 0.05
    assert res.v[60, 1] < res.v[50, 1] - 1.5  # the script slowed the leader (≥ 1.5 m/s in 1 s)


def test_a_red_stop_line_holds_traffic_only_while_active():
    sc = _scene()
    sc.add_vehicle(sc.ego_driver(15.0, lane_changes=False), 0, 0, s=20.0, v=10.0)
    red = np.arange(T) < 200  # red for 20 s
    sc.add_stop_line(0, 120.0, -1.75, 1.75, red)
    veh, res = _run(sc)
    front = res.s[:, 0] + veh.length[0] / 2
    assert front[:200].max() < 120.0 and res.v[190, 0] < 0.1  # waits at the line
    assert res.s[-1, 0] > 125.0 and res.v[-1, 0] > 3.0  # goes once it is green


@pytest.mark.parametrize("target", [8.0, 20.0])
def test_a_speed_script_only_slows(target):
    sc = _scene(speed_limit=12.0)
    ego = sc.add_vehicle(sc.ego_driver(12.0, lane_changes=False), 0, 0, s=20.0, v=10.0)
    sc.speed_profile(ego, 0, np.full(T, target), decel=3.0, accel=2.0)
    veh, res = _run(sc)
    if target < veh.v0[0]:
        assert res.v[-1, 0] == pytest.approx(target, abs=0.2)
    else:  # asking for more than the driver wants changes nothing
        free = _scene(speed_limit=12.0)
        free.vehicles = [dict(sc.vehicles[0])]
        np.testing.assert_allclose(res.v, _run(free)[1].v)
