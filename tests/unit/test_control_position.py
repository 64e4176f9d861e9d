"""Behaviours by position (issue 9 item 4): stops with traction-limited braking, widen/restore on the
robot's arc length, the legs gate, detours, waiting for a pedestrian, the lag monitor, cold start and
resume (issue 14: the controller re-aligns from the measured state), and the standstill hold.

Closed loops run the ideal plant (``plant_emulator.physics.PlantPhysics`` with the controller's own
parameters), through ``hil_gateway.hil.sim.run_closed_loop`` or a small loop of their own.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.controller import EventMpcController
from hil_gateway.control.legs import LegTargets
from hil_gateway.control.reference import ReferenceConfig
from hil_gateway.control.types import LegState
from hil_gateway.hil.sim import run_closed_loop
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.scenario import WorldObstacle, load_scenario, scenario_from_dict
from plant_emulator.physics import PlantPhysics

PARAMS = load_robot_params()
REACH = max(PARAMS.wheelbase_m / 2 + PARAMS.wheel_radius_m, PARAMS.length_m / 2)  # 0.75 m
TEST1_BOUNDS = (0.042, 0.043, 1.78)  # the paper's Test 1: X m, Y m, yaw deg


def line(length_m=30.0, speed=1.2, duration=20.0, obstacles=(), detection=10.0, controller="no2", **seg):
    doc = {
        "name": "line",
        "controller": controller,
        "duration_s": duration,
        "detection_range_m": detection,
        "speed": {"cruise_mps": speed, "initial_mps": speed},
        "path": [{"type": "straight", "length_m": length_m, **seg}],
        "obstacles": list(obstacles),
    }
    return scenario_from_dict(doc, "test")


def on_path(sc, s_m: float, v_mps: float, lateral_m: float = 0.0) -> np.ndarray:
    """State on the (straight, heading 0) path at arc length s_m, moving at v_mps."""
    X, Y, psi = sc.path.pose_at(s_m)
    w = v_mps / PARAMS.wheel_radius_m
    return np.array([X, Y + lateral_m, psi, v_mps, 0.0, 0.0, w, w, w, w])


@pytest.mark.parametrize("seen_m", [0.45, 0.3])
def test_late_wall_stops_with_traction_limited_braking_and_no_contact(seen_m):
    # a wall seen when the robot's front is seen_m before it, at 0.8 m/s: before, the stop was moved to
    # the comfort braking distance regardless of the wall (peak 1.1 m/s^2, torque never above 0.18 N m;
    # seen 0.3 m before: contact)
    wall = {"id": "wall", "kind": "wall", "s_m": 10.0, "width_m": 5.0, "height_m": 2.0, "length_m": 0.3}
    sc = line(20.0, 0.8, 14.0, [wall], detection=seen_m + REACH)
    res = run_closed_loop(sc, PARAMS, ControllerConfig.preset("no2"))
    m, a = res.metrics, res.log.arrays()
    assert m["decisions"] == {"wall": "stop"}
    assert m["collisions"] == 0 and m["contacts"] == []
    first_seen = int(np.argmax([b != "track" for b in a["behaviour"]]))
    assert 10.0 - (a["x"][first_seen, 0] + REACH) == pytest.approx(seen_m, abs=0.02)
    v = np.hypot(a["x"][:, 3], a["x"][:, 4])
    decel = -np.diff(v) / 0.02
    assert np.max(decel) > 3.0  # traction-limited braking, far above the comfort 0.5 m/s^2
    # N m: it used the torque (was 0.17 N m); the input-rate term ramps it (0.92 N m peak at 0.45 m)
    assert np.max(np.abs(a["u"])) > 0.6
    front = a["x"][-1, 0] + REACH
    assert 10.0 - seen_m < front < 10.0 - 0.15 and v[-1] < 0.01  # stopped before the wall, at rest
    assert res.metrics["max_abs_slip"] < 0.2  # below the tire's peak (17 % on dry asphalt) with margin
    assert res.controller.stats.stop_overruns == 0


def test_restore_waits_for_the_rear_to_clear_when_the_robot_lags_3_m():
    # re-timing off: the reference runs 3 m ahead of the robot; the restore must follow the robot
    box = {"id": "box", "kind": "box", "s_m": 12.0, "width_m": 1.6, "height_m": 0.4, "length_m": 0.6}
    sc = line(40.0, 1.2, 40.0, [box])
    ctl = EventMpcController(
        ControllerConfig.preset("no2"), PARAMS, sc, reference=ReferenceConfig(retime_lag_m=None)
    )
    ev = sc.obstacles[0].event(0.0)
    ctl.step(0.0, on_path(sc, 0.0, 1.2), [ev])  # aligned at cruise speed
    d_target = ctl.planner.plans["box"].d_target_m
    s_clear = 12.0 + 0.6 + REACH + ctl.planner.cfg.along_margin_m
    rows = []
    for k in range(1, 1400):
        t = 0.02 * k
        s_robot = max(0.0, 1.2 * (t - 2.5))  # stands for 2.5 s, then drives at 1.2 m/s: 3 m behind
        cmd = ctl.step(t, on_path(sc, s_robot, 1.2 if t > 2.5 else 0.0), [ev], legs=None)
        rows.append(
            (t, s_robot, cmd.track_m, cmd.info["s_ref_m"], cmd.info["lag_m"], cmd.info["lag_exceeded"])
        )
    t, s, d, s_ref, lag, exceeded = (np.array(c) for c in zip(*rows, strict=True))
    assert np.all(lag[t > 3.0] == pytest.approx(3.0, abs=0.05)) and np.all(exceeded[t > 3.0])
    # while any part of the robot is next to the box the track is the target (and the front entered the
    # zone only with it)
    beside = (s + REACH >= 12.0 - 0.2) & (s - REACH <= 12.6)
    assert np.any(beside) and np.all(d[beside] >= d_target - 1e-6)
    # the restore starts only after the rear has cleared, although the reference was there 2.5 s earlier
    wide = int(np.argmax(d >= d_target - 1e-6))
    first_narrower = wide + int(np.argmax(d[wide:] < d_target - 1e-6))
    assert first_narrower > wide
    assert s[first_narrower] >= s_clear - 1.2 * 0.02
    assert s_ref[first_narrower] > s_clear + 2.9


def test_lag_is_not_chased_the_law_is_re_timed_from_the_robot():
    sc = line(40.0, 1.2, 20.0)
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    ctl.step(0.0, on_path(sc, 0.0, 1.2))
    cmds = [ctl.step(0.02 * k, on_path(sc, 0.5, 0.0)) for k in range(1, 150)]  # the robot does not move
    lags = np.array([c.info["lag_m"] for c in cmds])
    assert ctl.stats.retimes >= 1 and np.max(lags) <= 0.5 + 1.2 * 0.02 + 1e-6  # bounded by the re-timing
    assert not any(c.info["lag_exceeded"] for c in cmds) and ctl.stats.lag_exceeded == 0
    # re-timed from the robot at rest: the reference starts again from 0 m/s at the scenario's accel
    retimed = [c for c in cmds if c.info["retimed"]]
    assert retimed and retimed[-1].info["v_ref_mps"] == pytest.approx(0.0, abs=1e-9)


def _jammed_legs_loop(sc, release_at_s: float | None, duration_s: float):
    """Closed loop where the legs do not move until release_at_s (cylinder targets not sent)."""
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    plant = PlantPhysics(PARAMS, sc)
    targets = LegTargets(PARAMS)
    rows = []
    for k in range(int(duration_s / 0.02)):
        t = 0.02 * k
        x = plant.state.copy()
        cmd = ctl.step(
            t, x, sc.visible_obstacles(x[0], x[1], x[2], t), LegState(plant.track_m, plant.body_raise_m)
        )
        plant.set_motor_torque(cmd.motor_torque_nm)
        if release_at_s is not None and t >= release_at_s:
            plant.set_cylinder_targets(targets.elongations(cmd))
        plant.advance(0.02)
        rows.append((t, x[0], math.hypot(x[3], x[4]), plant.track_m, cmd.behaviour))
    return ctl, plant, rows


def test_legs_gate_holds_before_a_box_until_the_legs_report_the_track():
    box = {"id": "box", "kind": "box", "s_m": 10.0, "width_m": 1.6, "height_m": 0.4, "length_m": 0.6}
    sc = line(25.0, 1.2, 30.0, [box])
    ctl, plant, rows = _jammed_legs_loop(sc, release_at_s=14.0, duration_s=26.0)
    t, X, v, track, beh = zip(*rows, strict=True)
    t, X, v, track = (np.array(c) for c in (t, X, v, track))
    zone_start = 10.0 - ctl.planner.cfg.zone_margin_m
    jammed = t < 14.0
    assert np.all(track[jammed] == pytest.approx(PARAMS.track_nominal_m))  # the legs report nominal
    assert np.max(X[jammed] + REACH) <= zone_start + 0.02  # the front never entered the zone
    assert np.min(v[(t > 8.0) & jammed]) < 0.02 and "hold" in set(np.array(beh)[jammed])  # held at rest
    assert plant.collisions == 0
    # the legs free again: they widen, the gate opens, the robot crosses without contact
    assert X[-1] - REACH > 10.6 and plant.collisions == 0
    d_target = ctl.planner.plans["box"].d_target_m
    crossing = (X + REACH > 10.0) & (X - REACH < 10.6)
    assert np.all(track[crossing] >= d_target - ctl.planner.cfg.pose_tolerance_m - 1e-6)


def test_detour_passes_beside_a_box_when_the_path_has_room():
    box = {"id": "crate", "kind": "box", "s_m": 14.0, "width_m": 1.0, "height_m": 2.0, "length_m": 0.6}
    sc = line(32.0, 1.0, 36.0, [box], controller="no1", free_width_left_m=3.0)
    res = run_closed_loop(sc, PARAMS)
    m, a = res.metrics, res.log.arrays()
    plan = res.controller.planner.plans["crate"]
    assert m["decisions"] == {"crate": "detour"} and plan.offset_m > 0.0  # to the free (left) side
    assert plan.offset_m == pytest.approx(0.5 + 0.75 + 0.3)  # half width + half robot + clearance
    assert m["collisions"] == 0 and m["completed"], m
    lat = a["x"][:, 1]  # the path runs along +X: Y is the lateral offset
    beside = (a["x"][:, 0] + REACH > 14.0) & (a["x"][:, 0] - REACH < 14.6)
    assert np.min(lat[beside]) > plan.offset_m - 0.1  # out by the planned offset next to the box
    assert "detour" in a["behaviour"] and abs(lat[-1]) < 0.05  # back on the path at the end
    assert m["max_abs_slip"] < 0.1


def test_no_detour_without_known_free_space_stops_instead():
    box = {"id": "crate", "kind": "box", "s_m": 14.0, "width_m": 1.0, "height_m": 2.0, "length_m": 0.6}
    sc = line(32.0, 1.0, 10.0, [box])  # free widths not given: the robot stays on its path
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    ctl.step(0.0, on_path(sc, 5.0, 1.0), [sc.obstacles[0].event(0.0)])
    assert ctl.planner.plans["crate"].decision == "stop"


def test_robot_waits_for_a_crossing_pedestrian_and_goes_after_he_has_passed():
    # a pedestrian walks across the path at s = 10 m from 3 m right to the left at 0.5 m/s
    sc = line(25.0, 1.0, 40.0)
    ped = WorldObstacle("ped", "pedestrian", 10.0, -3.0, 0.5, 1.75, 0.4)
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    plant = PlantPhysics(PARAMS, sc)
    targets = LegTargets(PARAMS)
    rows = []
    for k in range(int(30.0 / 0.02)):
        t = 0.02 * k
        y_ped = -3.0 + 0.5 * t
        sc.obstacles = [dataclasses.replace(ped, lateral_m=y_ped)]  # the plant checks contacts against it
        x = plant.state.copy()
        ev = dataclasses.replace(sc.obstacles[0].event(t), vel_lateral_mps=0.5)
        seen = [ev] if abs(y_ped) < 8.0 else []
        cmd = ctl.step(t, x, seen, LegState(plant.track_m, plant.body_raise_m))
        plant.set_motor_torque(cmd.motor_torque_nm)
        plant.set_cylinder_targets(targets.elongations(cmd))
        plant.advance(0.02)
        rows.append((t, x[0], math.hypot(x[3], x[4]), y_ped, cmd.behaviour))
    t, X, v, y, beh = zip(*rows, strict=True)
    t, X, v, y = (np.array(c) for c in (t, X, v, y))
    assert plant.collisions == 0
    assert ctl.planner.plans["ped"].decision == "wait" and "wait" in beh
    corridor = 0.75 + 0.5 + 0.25  # robot half width + clearance + half the pedestrian
    # while he is in the robot's corridor the robot's front stays before his near edge
    inside = np.abs(y) <= corridor
    assert np.all(X[inside] + REACH < 10.0)
    waiting = (v < 0.02) & (t < 15.0)
    assert np.any(waiting) and np.all(X[waiting] + REACH < 10.0 - 0.9)  # it stood still, 1 m before him
    # it passes him only after he has left the corridor, and completes the path
    at_ped = int(np.argmax(X + REACH >= 10.0))
    assert X[at_ped] + REACH >= 10.0 and y[at_ped] > corridor
    assert X[-1] == pytest.approx(25.0, abs=0.2) and v[-1] < 0.05


def _rest_state(sc, s_m: float, lateral_m: float) -> np.ndarray:
    x = on_path(sc, s_m, 0.0)
    X, Y, psi = sc.path.pose_at(s_m)
    x[0], x[1] = X - math.sin(psi) * lateral_m, Y + math.cos(psi) * lateral_m
    return x


def _max_errors(a, t0: float, t1: float) -> tuple[float, float, float]:
    sel = (a["t"] >= t0) & (a["t"] <= t1)
    e = np.abs(a["error"][sel])
    return float(np.max(e[:, 0])), float(np.max(e[:, 1])), float(np.rad2deg(np.max(e[:, 2])))


@pytest.mark.slow
def test_start_from_rest_with_a_lateral_offset_tracks_within_test1_bounds_5_s_later():
    # Test 1's reference starts at 1.5 m/s; the robot stands still 0.1 m left of it: the first cycle
    # re-aligns the law at the robot (from rest, the scenario's acceleration)
    sc = load_scenario("test1", wheel_radius_m=PARAMS.wheel_radius_m)
    init = _rest_state(sc, 0.0, 0.1)
    res = run_closed_loop(sc, PARAMS, duration_s=12.0, initial_state=init, plant="ideal")
    a = res.log.arrays()
    assert a["x"][0, 3] == 0.0 and a["error"][0, 1] == pytest.approx(0.1)
    ex, ey, eyaw = _max_errors(a, 5.0, 12.0)
    assert ex <= TEST1_BOUNDS[0] and ey <= TEST1_BOUNDS[1] and eyaw <= TEST1_BOUNDS[2], (ex, ey, eyaw)
    assert res.metrics["max_abs_slip"] < 0.1 and res.metrics["fallbacks"] == 0
    # the default plant (drive lag, INS errors, estimator): the same tracking bounds 5 s later, and the
    # start no longer spins a wheel (measured: peak slip 8-9 % on seeds 0-2; before the slip band narrowed
    # with speed, above 10 % for 0.16 s)
    res = run_closed_loop(sc, PARAMS, duration_s=12.0, initial_state=init, plant="bitnaza", seed=0)
    ex, ey, eyaw = _max_errors(res.log.arrays(), 5.0, 12.0)
    assert ex <= TEST1_BOUNDS[0] and ey <= TEST1_BOUNDS[1] and eyaw <= TEST1_BOUNDS[2], (ex, ey, eyaw)
    assert res.metrics["slip_over_bound_s"] == 0.0 and res.metrics["max_abs_slip"] < 0.1
    assert res.metrics["fallbacks"] == 0


@pytest.mark.slow
def test_resume_after_a_stop_short_of_the_reference_tracks_within_test1_bounds_5_s_later():
    sc = load_scenario("test1", wheel_radius_m=PARAMS.wheel_radius_m)
    ctl = EventMpcController(ControllerConfig.preset("no1"), PARAMS, sc)
    plant = PlantPhysics(PARAMS, sc)
    targets = LegTargets(PARAMS)
    t_mission = 0.0

    def cycle(rows):
        nonlocal t_mission
        x = plant.state.copy()
        cmd = ctl.step(t_mission, x, [], LegState(plant.track_m, plant.body_raise_m))
        plant.set_motor_torque(cmd.motor_torque_nm)
        plant.set_cylinder_targets(targets.elongations(cmd))
        plant.advance(0.02)
        rows.append((t_mission, cmd.tracking_error.copy(), cmd.motor_torque_nm.copy()))
        t_mission += 0.02

    before: list = []
    for _ in range(150):  # 3 s of tracking
        cycle(before)
    # safe stop: the service brakes the wheels (u = -k w, bounded) until the robot stands still
    while math.hypot(plant.state[3], plant.state[4]) > 0.01:
        plant.set_motor_torque(np.clip(-0.3 * plant.state[6:10], -1.5, 1.5))
        plant.advance(0.02)
    plant.set_motor_torque(np.zeros(4))
    # the mission went on meanwhile: the reference is 1.5 m ahead when the resume comes
    s_robot = sc.path.project(plant.state[0], plant.state[1])[0]
    while float(ctl.law.s_at(t_mission)) < s_robot + 1.5:
        t_mission += 0.02
    assert 1.0 <= float(ctl.law.s_at(t_mission)) - s_robot <= 2.0
    ctl.reset(t_mission, plant.state.copy())
    t_resume = t_mission
    after: list = []
    for _ in range(int(8.0 / 0.02)):
        cycle(after)
    t = np.array([r[0] for r in after]) - t_resume
    err = np.array([r[1] for r in after])
    u = np.array([r[2] for r in after])
    late = t >= 5.0
    ex, ey = np.max(np.abs(err[late, 0])), np.max(np.abs(err[late, 1]))
    eyaw = np.rad2deg(np.max(np.abs(err[late, 2])))
    assert ex <= TEST1_BOUNDS[0] and ey <= TEST1_BOUNDS[1] and eyaw <= TEST1_BOUNDS[2], (ex, ey, eyaw)
    assert abs(err[0, 0]) < 0.05  # re-aligned: no 1.5 m error to chase at the resume
    # no bang-bang: the torque is not at the bound, and it does not flip sign every cycle
    assert np.max(np.abs(u)) < 0.9 * ctl.cfg.u_max_nm
    assert np.mean(np.diff(np.sign(u[:, 0])) != 0) < 0.1
    assert plant.max_abs_slip < 0.1 and ctl.stats.resets == 1


def test_standstill_at_the_end_holds_without_chatter():
    sc = line(6.0, 1.0, 12.0)
    res = run_closed_loop(sc, PARAMS)
    a = res.log.arrays()
    m = res.metrics
    assert m["completed"] and m["final_distance_m"] < 0.05 and m["overshoot_m"] < 0.05
    last = a["t"] > 10.0  # the law stands still from about 7 s on
    assert np.max(np.abs(a["u"][last])) < 0.05  # N m: no torque to speak of
    assert np.max(np.abs(a["x"][last, 3])) < 0.01
    flips = np.sum(np.diff(np.sign(a["u"][last, 0])) != 0)
    assert flips <= 2
