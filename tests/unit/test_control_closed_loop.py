"""Closed loop: full Test 1 (slow) at or below the paper's figures; a stop before an uncrossable obstacle."""

from __future__ import annotations

import pytest

from hil_gateway.control.config import ControllerConfig
from hil_gateway.hil.sim import run_closed_loop
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.scenario import load_scenario, scenario_from_dict


@pytest.mark.slow
def test_test1_closed_loop_meets_the_paper():
    params = load_robot_params()
    sc = load_scenario("test1", wheel_radius_m=params.wheel_radius_m)
    res = run_closed_loop(sc, params, ControllerConfig.preset("no1"), plant="ideal")
    m = res.metrics
    assert m["completed"] and not m["diverged"]
    assert m["cycles"] == round(sc.duration_s / 0.02)
    # the paper's Test 1: 0.042 m, 0.043 m, 1.78 deg (on their Adams prototype; ours is the model)
    assert m["max_abs_error_x_m"] <= 0.042
    assert m["max_abs_error_y_m"] <= 0.043
    assert m["max_abs_error_yaw_deg"] <= 1.78
    assert m["fallbacks"] == 0 and m["collisions"] == 0
    assert m["max_abs_slip"] < 0.05


def test_uncrossable_obstacle_stops_the_robot_before_it():
    params = load_robot_params()
    doc = {
        "name": "stop",
        "duration_s": 14.0,
        "detection_range_m": 8.0,
        "speed": {"cruise_mps": 1.2, "initial_mps": 1.2},
        "path": [{"type": "straight", "length_m": 30.0}],
        "obstacles": [{"id": "ped", "kind": "pedestrian", "s_m": 10.0, "width_m": 0.5, "height_m": 1.65}],
    }
    sc = scenario_from_dict(doc)
    res = run_closed_loop(sc, params, ControllerConfig.preset("no2"), plant="ideal")
    m = res.metrics
    assert m["decisions"] == {"ped": "stop"} and m["collisions"] == 0
    assert not m["completed"]  # it did not try to cross
    front = m["final_s_m"] + 0.75  # robot front = centre + half body length
    assert 10.0 - 1.5 < front < 10.0  # stopped about 1 m before the obstacle
    assert abs(res.log.arrays()["x"][-1, 3]) < 0.01  # standing still
