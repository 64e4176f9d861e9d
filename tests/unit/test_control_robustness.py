"""What the service needs from the controller: bad inputs never raise and never command something
dangerous (runaway on a frozen state, wheel spin from a start offset, a reference that stops at once)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_control_mpc import _behind_reference_problem, straight  # tests/unit is on sys.path (no __init__.py)

from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.controller import EventMpcController, traction_decel_mps2
from hil_gateway.control.mpc import slip_velocity_rows
from hil_gateway.hil.sim import run_closed_loop
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.obstacles import ObstacleEvent
from hil_gateway.world.scenario import load_scenario

PARAMS = load_robot_params()


def box(oid: str, s_m: float, width: float = 1.6, height: float = 0.4, length: float = 0.6) -> ObstacleEvent:
    return ObstacleEvent(oid, 0.0, s_m, 0.0, width, height, length, "box")


def finite_command(cmd) -> bool:
    return bool(
        np.all(np.isfinite(cmd.motor_torque_nm))
        and np.all(np.isfinite(cmd.steering_rad))
        and np.isfinite(cmd.track_m)
        and np.isfinite(cmd.body_raise_m)
    )


@pytest.mark.parametrize(
    "event",
    [
        box("far", 1e6),  # beyond the path's end: the reference never reaches it
        box("long", 12.0, length=1e9),  # never cleared
        box("huge", 1e300),
    ],
)
def test_obstacle_the_reference_never_reaches_gives_finite_commands(event):
    sc = straight()
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    x = sc.initial_state
    for k in range(5):
        cmd = ctl.step(0.02 * k, x + np.array([0.02 * k, 0, 0, 0, 0, 0, 0, 0, 0, 0]), [event])
        assert finite_command(cmd) and cmd.solver_ok, cmd.info["status"]


def test_obstacle_behind_the_robot_is_ignored():
    sc = straight()
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    x = sc.initial_state.copy()
    x[0] = 10.0
    cmd = ctl.step(10.0, x, [box("behind", 2.0, width=5.0, height=3.0)])  # uncrossable, but passed
    assert ctl.planner.plans["behind"].decision == "passed"
    assert ctl.planner.stop_s_m() is None and cmd.behaviour == "track"


def test_garbage_obstacle_lists_are_counted_not_raised():
    sc = straight()
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    x = sc.initial_state
    cmd = ctl.step(0.0, x, None)
    assert cmd.solver_ok
    bad = [None, object(), dataclasses.replace(box("b", 12.0), width_m=True), box("ok", 20.0)]
    bad.append(dataclasses.replace(box("s", 12.0), width_m="1.6"))
    cmd = ctl.step(0.02, x + np.array([0.02, 0, 0, 0, 0, 0, 0, 0, 0, 0]), bad)
    assert cmd.solver_ok and ctl.stats.bad_obstacle == 4 and list(ctl.planner.plans) == ["ok"]


def test_frozen_state_is_stale_and_the_plan_runs_out_to_zero_torque():
    sc = straight()
    cfg = ControllerConfig.preset("no2", stale_repeats=2)  # opt-in (the service's supervisor does it)
    ctl = EventMpcController(cfg, PARAMS, sc)
    x = sc.initial_state  # moving at 1 m/s
    cmds = [ctl.step(0.02 * k, x) for k in range(cfg.stale_repeats + cfg.nc_steps + 3)]
    assert all(c.solver_ok for c in cmds[: cfg.stale_repeats])
    stale = cmds[cfg.stale_repeats :]
    assert not any(c.solver_ok for c in stale) and "stale" in stale[0].info["status"]
    assert ctl.stats.stale_state == len(stale)
    assert np.all(stale[-1].motor_torque_nm == 0.0)  # the Nc planned inputs are used up
    assert ctl.stats.zero_torque >= 1
    # a fresh state gives a normal solve again (cold start)
    cmd = ctl.step(0.02 * len(cmds), x + np.array([0.01, 0, 0, 0, 0, 0, 0, 0, 0, 0]))
    assert cmd.solver_ok and finite_command(cmd)
    # a robot at rest repeats its state legitimately
    rest = EventMpcController(cfg, PARAMS, straight(speed=0.5))
    x0 = np.zeros(10)
    assert all(rest.step(0.02 * k, x0).info["status"].find("stale") < 0 for k in range(4))


def test_the_stale_state_check_is_off_by_default():
    # quantized CAN measurements (INS at standstill, encoder speeds) repeat legitimately; stream ages are
    # the service supervisor's job (per-stream time-outs)
    sc = straight()
    cfg = ControllerConfig.preset("no2")
    assert cfg.stale_repeats == 0
    ctl = EventMpcController(cfg, PARAMS, sc)
    cmds = [ctl.step(0.02 * k, sc.initial_state) for k in range(5)]
    assert all(c.solver_ok for c in cmds) and ctl.stats.stale_state == 0


def test_late_uncrossable_obstacle_brakes_at_the_traction_limited_deceleration():
    # before: a stop closer than the comfort braking distance was moved out to where 2 x decel_mps2 ends
    # (through the wall); now the reference brakes at once with the hard, traction-limited deceleration
    sc = straight(speed=1.5)
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    x = sc.initial_state.copy()
    x[0] = 9.0
    ctl.step(6.0, x, [box("wall", 9.5, width=5.0, height=3.0)])  # stop point lies behind the robot
    t = np.arange(6.0, 10.0, 0.005)
    v = ctl.law.v_at(t)
    decel = -np.diff(v) / 0.005
    assert v[0] == pytest.approx(1.5, abs=0.01) and v[-1] == 0.0
    moving = v[1:] > 1e-6
    a_hard = ctl.ref.a_hard_mps2
    a_tire = traction_decel_mps2(PARAMS, sc.surface, ctl.cfg.u_max_nm)
    assert 4.0 < a_hard <= a_tire < 12.0  # a fraction of what the tires transmit on dry asphalt
    assert np.max(decel[moving]) == pytest.approx(a_hard, rel=1e-6)  # not the comfort 0.5 m/s^2
    assert float(ctl.law.s_final_m) == pytest.approx(9.0 + 1.5**2 / (2.0 * a_hard))  # stops at once
    assert np.max(-np.diff(v)) <= a_hard * 0.005 + 1e-9  # a ramp, no step to standstill


@pytest.mark.parametrize("lateral_m", [0.3, -0.3])
def test_start_off_the_reference_converges_without_wheel_spin(lateral_m):
    sc = dataclasses.replace(
        load_scenario("test1", wheel_radius_m=PARAMS.wheel_radius_m), initial_offset=(0.0, lateral_m, 0.0)
    )
    res = run_closed_loop(sc, PARAMS, ControllerConfig.preset("no1"), duration_s=6.0, plant="ideal")
    a = res.log.arrays()
    assert res.metrics["max_abs_slip"] < 0.1  # 10 %: below the Burckhardt peak (about 17 % on dry asphalt)
    assert np.max(np.abs(a["x"][:, 3])) < 1.7  # no runaway (reference 1.5 m/s)
    assert abs(a["error"][-1, 1]) < 0.05 and abs(a["error"][-1, 0]) < 0.05


def test_a_measured_slip_inside_the_dead_band_costs_nothing():
    # the measured slip velocity (INS velocity vs encoder speed) carries sensor noise (0.02-0.03 m/s):
    # inside the band (0.06 m/s) the first command is the one without any slip penalty; a plan at the
    # traction limit (0.5 m behind the reference), whose slip leaves the band, is pulled back by it
    sc = straight()
    x = sc.initial_state.copy()
    x[3] += 0.04  # 0.04 m/s apparent slip on every wheel (2 sigma of the INS velocity noise)
    first = {}
    for sw in (0.0, 30.0):
        ctl = EventMpcController(ControllerConfig.preset("no2", slip_weight=sw), PARAMS, sc)
        first[sw] = ctl.step(0.0, x).motor_torque_nm
    assert np.allclose(first[0.0], first[30.0], atol=1e-6)
    slip = {}
    for sw in (0.0, 30.0):  # the solver alone: the controller would re-align its time law with the robot
        ctl = EventMpcController(ControllerConfig.preset("no2", slip_weight=sw), PARAMS, sc)
        _, x, data = _behind_reference_problem(ctl, 0.5)
        Ubar, Xbar = ctl._initial_guess(x, data.p)
        res = ctl.solver.solve(data, Ubar, Xbar, iterations=ctl.cfg.startup_iterations)
        plan = res.X[1:]  # the plan's states x_1..x_N
        slip[sw] = np.max(np.abs(np.einsum("kij,kj->ki", slip_velocity_rows(data.p, PARAMS), plan)))
    assert slip[0.0] > ctl.cfg.slip_deadband_mps  # without the penalty the plan leaves the band
    assert slip[30.0] < slip[0.0] - 0.005  # the penalty pulls it back
