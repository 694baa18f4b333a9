"""A scene under construction (``synthetic/scene``): placing vehicles and scripted entities
(walkers, crossers, parked cars, stop lines), the background kept within the track budget,
the arrays handed to the simulator (with the expert made more cautious, agents dropped and
scripts re-indexed), and the driver parameters' ranges."""

from __future__ import annotations

import numpy as np
import pytest

from rad2cli.data.sources.synthetic.config import SyntheticConfig
from rad2cli.data.sources.synthetic.layouts import open_road
from rad2cli.data.sources.synthetic.scene import (
    VEHICLE_FIELDS,
    Scene,
    driver_params,
    ego_params,
)
from rad2cli.data.sources.synthetic.traffic import (
    KIND_CYCLIST,
    KIND_PEDESTRIAN,
    KIND_PHANTOM,
    CutIn,
)


def _scene(max_tracks=40, steps=101) -> Scene:
    lay = open_road(np.random.default_rng(0), length_m=300.0, n_fwd=2, n_onc=0, lane_width_m=3.5,
                    speed_limit_mps=13.9, curves=[], parking=True, crosswalk_s=[], spacing_m=1.5)
    return Scene("test", lay, steps, 0.1, np.random.default_rng(1), SyntheticConfig(max_tracks=max_tracks))


def test_add_vehicle_and_lane_offsets():
    sc = _scene()
    assert sc.add_vehicle(sc.ego_driver(13.9, False), 0, 0, s=10.0, v=5.0) == 0
    assert sc.add_vehicle(sc.driver(13.9), 0, 1, s=40.0, v=6.0, key=True) == 1
    assert sc.key_vehicles == {1} and sc.vehicles[1]["s"] == 40.0 and sc.vehicles[1]["lane"] == 1
    assert (sc.lane_d(0, 0, 10.0), sc.lane_d(0, 1, 10.0)) == (-5.25, -1.75)


def test_a_crosser_waits_crosses_then_walks_on():
    sc = _scene()
    i = sc.add_crosser(0, s=50.0, d_start=-9.0, d_end=0.0, speed=1.5, t_start_s=2.0, key=True)
    p = sc.scripted[i]
    assert p["kind"] == KIND_PEDESTRIAN and (p["length"], p["width"]) == (0.6, 0.6) and sc.key_scripted == {i}
    assert p["d"][:21].tolist() == [-9.0] * 21  # waits until 2 s
    assert p["d"][40] == pytest.approx(-9.0 + 1.5 * 2.0)  # 2 s into the crossing
    assert p["d"][-1] == 0.0 and p["s"][60] == 50.0  # across at 8 s, then along the sidewalk
    assert abs(p["s"][-1] - 50.0) == pytest.approx(1.5 * 2.0)


def test_stop_lines_are_invisible_and_parking_fills_the_strip():
    sc = _scene()
    red = np.arange(101) < 50
    i = sc.add_stop_line(0, 100.0, -7.0, 0.0, red)
    p = sc.scripted[i]
    assert p["kind"] == KIND_PHANTOM and p["length"] == 0.0 and p["width"] == pytest.approx(6.6)
    assert p["d"][0] == -3.5 and p["active"].tolist() == red.tolist()
    sc.add_parking(0.0, 300.0, max_cars=5, avoid=[(100.0, 150.0)])
    cars = sc.scripted[1:]
    assert len(cars) == 5 and all(abs(c["d"][0] - sc.layout.parking_d_m) <= 0.1 for c in cars)
    assert all(not (100.0 - 5 <= c["s"][0] <= 150.0 + 5) for c in cars)


def test_admit_background_keeps_the_nearest_within_the_budget():
    sc = _scene(max_tracks=5)
    sc.add_vehicle(sc.ego_driver(13.9, False), 0, 0, s=100.0, v=5.0)
    sc.add_walker(0, 10.0, -12.0, 1.2)
    sc.add_stop_line(0, 50.0, -7.0, 0.0, np.ones(101, bool))  # not logged: does not count
    sc.background = [dict(sc.driver(13.9), road=0, lane=1, s=s, v=5.0) for s in (10.0, 95.0, 160.0, 104.0, 250.0)]
    sc.admit_background(ego_s=100.0)
    assert [v["s"] for v in sc.vehicles[1:]] == [104.0, 95.0, 160.0] and sc.background == []  # 5 - ego - walker


def test_arrays_for_the_simulator():
    sc = _scene()
    sc.add_vehicle(sc.ego_driver(13.9, False), 0, 0, s=10.0, v=5.0)
    for s in (30.0, 60.0, 90.0):
        sc.add_vehicle(sc.driver(13.9), 0, 1, s=s, v=5.0)
    sc.speed_profile(3, 90, np.full(30, 2.0), decel=3.0, accel=1.0)  # runs past the last step: cut
    sc.cut_ins.append(CutIn(vehicle=3, target_lane=0, min_gap_m=10.0, min_s_m=0.0, earliest_step=0,
                            latest_step=50, duration_s=3.0, post_speed_mps=4.0, post_decel_mps2=2.0,
                            post_delay_steps=0, post_steps=10))
    veh, keep = sc.vehicle_arrays({1}, cautious=1)
    assert keep.tolist() == [0, 2, 3] and veh.s.tolist() == [10.0, 60.0, 90.0]
    assert set(VEHICLE_FIELDS) == set(veh.__dataclass_fields__) and veh.delay_steps.dtype == np.int64
    base, _ = sc.vehicle_arrays(set(), cautious=0)
    assert veh.headway[0] == pytest.approx(base.headway[0] + 0.3)
    assert veh.delay_steps[0] == max(0, base.delay_steps[0] - 2) and veh.headway[1] == base.headway[2]
    script = sc.speed_script(keep)
    assert script.v_target.shape == (101, 3) and np.isnan(script.v_target[:90]).all()
    assert script.v_target[90:, 2].tolist() == [2.0] * 11 and np.isnan(script.v_target[:, :2]).all()
    (ci,) = sc.cut_in_list(keep, cautious=2)
    assert ci.vehicle == 2 and ci.min_gap_m == 16.0
    assert sc.cut_in_list(np.array([0, 1, 2]), cautious=0) == []
    scr, skeep = sc.scripted_arrays(set())
    assert scr.s.shape == (101, 0) and skeep.size == 0
    sc.add_walker(0, 10.0, -12.0, 1.2)
    scr, _ = sc.scripted_arrays(set())
    np.testing.assert_allclose(scr.v_long[:, 0], 1.2)
    np.testing.assert_allclose(scr.d_dot[:, 0], 0.0)


def test_driver_parameter_ranges():
    r = np.random.default_rng(3)
    ds = [driver_params(r, 10.0) for _ in range(300)]
    assert all(8.5 <= d["v0"] <= 11.5 and 1.0 <= d["headway"] <= 1.8 and d["b_max"] == 9.0 for d in ds)
    trucks = [d for d in ds if d["length"] >= 8.0]
    assert 0 < len(trucks) < 60 and all(d["width"] == 2.5 and d["a_max"] == 0.8 for d in trucks)
    cyc = driver_params(r, 10.0, KIND_CYCLIST)
    assert (cyc["length"], cyc["width"], cyc["lc_enabled"]) == (1.8, 0.7, False) and 4.0 <= cyc["v0"] <= 7.0
    c = SyntheticConfig(ego_reaction_delay_s=(0.3, 0.3))
    e = ego_params(r, c, 40.0, lane_changes=True)
    assert e["delay_steps"] == 3 and e["v0"] == 29.0 and e["lc_enabled"] is True and e["b_max"] == 7.5
