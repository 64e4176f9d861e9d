"""The MPC (eqs 12-15): horizon cut, move blocking, input bounds, fallback, and a short closed loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.controller import EventMpcController, ackermann_angles_vec
from hil_gateway.control.mpc import StageData, block_index
from hil_gateway.hil.sim import run_closed_loop
from hil_gateway.model.params import load_robot_params
from hil_gateway.model.steering import ackermann_angles
from hil_gateway.world.obstacles import ObstacleEvent
from hil_gateway.world.scenario import scenario_from_dict

PARAMS = load_robot_params()


def straight(length_m: float = 30.0, speed: float = 1.0, duration: float = 10.0, obstacles=()) -> object:
    doc = {
        "name": "straight",
        "controller": "no2",
        "duration_s": duration,
        "speed": {"cruise_mps": speed, "initial_mps": speed, "stop_at_end": False},
        "path": [{"type": "straight", "length_m": length_m}],
        "obstacles": list(obstacles),
    }
    return scenario_from_dict(doc, "test")


def test_block_index_holds_the_last_input_after_nc():
    cfg = ControllerConfig.preset("no1")
    idx = block_index(cfg)
    assert list(idx[:30]) == list(range(30))
    assert set(idx[29:]) == {29} and len(idx) == 60
    idx2 = block_index(ControllerConfig.preset("no2"))
    assert list(idx2) == [0, 1, 2, 3] + [4] * 16


def test_presets_match_the_paper():
    no1, no2 = ControllerConfig.preset("no1"), ControllerConfig.preset("no2")
    assert (no1.np_steps, no1.nc_steps, no2.np_steps, no2.nc_steps) == (60, 30, 20, 5)
    assert (no1.q_pos, no1.q_yaw, no1.r_u, no1.u_min_nm, no1.u_max_nm) == (1.0, 10.0, 1.0, -10.0, 10.0)
    with pytest.raises(ValueError):
        ControllerConfig.preset("no1", nc_steps=61)
    with pytest.raises(ValueError):
        ControllerConfig.preset("no3")


def test_vectorised_ackermann_equals_the_model_function():
    for kappa in (-0.3, -0.05, 0.0, 0.02, 0.4):
        for d in (1.4, 1.78):
            ref = ackermann_angles(abs(kappa), np.sign(kappa), PARAMS.wheelbase_m, d)
            got = ackermann_angles_vec(np.array([kappa]), PARAMS.wheelbase_m, np.array([d]))[0]
            np.testing.assert_allclose(got, ref, atol=1e-12)


def test_horizon_is_cut_at_the_next_switch_time():
    sc = straight(60.0, 1.0, 40.0)
    cfg = ControllerConfig.preset("no1", min_horizon_steps=3)
    ctl = EventMpcController(cfg, PARAMS, sc)
    box = ObstacleEvent("box", 0.0, 20.0, 0.0, 1.6, 0.4, 0.6, "box")
    ctl.planner.update([box], 0.0, ctl.time_of_s)
    t_up0 = ctl.planner.switch_times()[0]
    assert ctl.horizon_steps(t_up0 - 5.0) == 60  # switch beyond the 1.2 s horizon: full horizon
    assert ctl.horizon_steps(t_up0 - 0.5) == 25  # 0.5 s / 20 ms
    assert ctl.horizon_steps(t_up0 - 0.03) == 3  # floored at min_horizon_steps
    assert ctl.horizon_steps(t_up0) == pytest.approx(
        min(60, np.ceil((ctl.planner.switch_times()[1] - t_up0) / 0.02))
    )
    # disabled: never cut
    ctl_nc = EventMpcController(dataclasses.replace(cfg, horizon_cut=False), PARAMS, sc)
    ctl_nc.planner.update([box], 0.0, ctl_nc.time_of_s)
    assert ctl_nc.horizon_steps(t_up0 - 0.5) == 60
    # the controller reports the cut horizon and solves fewer active inputs near the switch (the robot
    # where its reference is: the plan is scheduled on the robot's arc length)
    x = sc.initial_state.copy()
    x[0] = float(ctl.law.s_at(t_up0 - 0.5))
    cmd = ctl.step(t_up0 - 0.5, x, [box])
    assert cmd.info["n_eff"] == 25 and cmd.solver_ok


def test_track_width_enters_the_prediction_per_stage_during_widening():
    sc = straight(60.0, 1.0, 40.0)
    ctl = EventMpcController(ControllerConfig.preset("no1"), PARAMS, sc)
    box = ObstacleEvent("box", 0.0, 20.0, 0.0, 1.6, 0.4, 0.6, "box")
    ctl.planner.update([box], 0.0, ctl.time_of_s)
    t_up0, t_up1 = ctl.planner.switch_times()[:2]
    _, _, p = ctl.horizon(0.5 * (t_up0 + t_up1))
    d = p[:, 4]
    assert ctl.planner.gamma_at(0.5 * (t_up0 + t_up1)) == 1
    assert np.all(np.diff(d) >= -1e-12) and d[-1] - d[0] > 0.05  # time-varying d(t) over the horizon
    _, _, p0 = ctl.horizon(t_up0 - 3.0)
    assert np.ptp(p0[:, 4]) == 0.0  # Gamma = 0: constant track over the horizon


def _behind_reference_problem(ctl, lag_m: float):
    """Robot far behind its reference: the unconstrained optimum needs more than 10 N m."""
    t = 2.0
    _, x_ref, p = ctl.horizon(t)
    x = ctl.scenario.initial_state.copy()
    x[0] = x_ref[0, 0] - lag_m
    return t, x, StageData(x0=x, x_ref=x_ref, p=p, n_eff=ctl.cfg.np_steps)


def test_inputs_respect_the_bounds_when_the_optimum_is_outside():
    sc = straight()
    # the QP alone: 10 N m without a traction bound spins the wheels, which the safeguard rightly rejects
    # (docs/controller.md "Safeguard"), and the input-rate penalty would keep the torque off the bound
    cfg = ControllerConfig.preset(
        "no2",
        slip_weight=0.0,
        traction_factor=None,
        line_search=False,
        du_weight=0.0,
        diverge_slip_mps=1e3,
        diverge_speed_mps=1e3,
        diverge_pos_m=1e3,
    )
    ctl = EventMpcController(cfg, PARAMS, sc)
    t, x, data = _behind_reference_problem(ctl, 3.0)
    Ubar, Xbar = ctl._initial_guess(x, data.p)
    res = ctl.solver.solve(data, Ubar, Xbar, iterations=1)
    assert res.ok, res.status
    assert res.info["qp_status"] == "daqp"  # the unconstrained optimum violated the bounds
    assert np.all(res.U <= 10.0 + 1e-9) and np.all(res.U >= -10.0 - 1e-9)
    assert np.max(res.U) > 10.0 - 1e-6  # the bound is active: it really limited the solution


def test_ipopt_solution_respects_the_bounds():
    sc = straight()
    ctl = EventMpcController(ControllerConfig.preset("no2", solver="ipopt"), PARAMS, sc)
    t, x, data = _behind_reference_problem(ctl, 0.5)
    Ubar, Xbar = ctl._initial_guess(x, data.p)
    res = ctl.solver.solve(data, Ubar, Xbar)
    assert res.ok, res.status
    assert np.all(np.abs(res.U) <= 10.0 + 1e-6) and np.max(res.U) > 0.5  # it pushes to catch up


def test_rti_and_ipopt_solve_the_same_problem():
    sc = straight()
    rti = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    ipo = EventMpcController(ControllerConfig.preset("no2", solver="ipopt"), PARAMS, sc)
    t, x, data = _behind_reference_problem(rti, 0.05)
    Ubar, Xbar = rti._initial_guess(x, data.p)
    r1 = rti.solver.solve(data, Ubar, Xbar, iterations=8)
    r2 = ipo.solver.solve(data, Ubar, Xbar)
    assert r1.ok and r2.ok
    # exact sensitivities: the converged RTI is IPOPT's solution (before, with the dropped dA/dx terms,
    # they differed by 0.02 N m)
    np.testing.assert_allclose(r1.U, r2.U, atol=1e-6)  # N m
    np.testing.assert_allclose(r1.X, r2.X, atol=1e-6)


def test_fallback_on_nan_state_and_on_time_out():
    sc = straight()
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    x = sc.initial_state
    first = ctl.step(0.0, x)
    assert first.solver_ok
    plan_next = ctl._U[0].copy()  # shifted plan: what a fallback must apply next
    bad = x.copy()
    bad[3] = np.nan
    cmd = ctl.step(0.02, bad)
    assert not cmd.solver_ok and "bad state" in cmd.info["status"]
    np.testing.assert_array_equal(cmd.motor_torque_nm, plan_next)
    assert np.all(np.isfinite(cmd.motor_torque_nm)) and ctl.stats.bad_state == 1
    # a real time-out: a budget of 0 s is always exceeded
    ctl_to = EventMpcController(ControllerConfig.preset("no2", timeout_s=0.0), PARAMS, sc)
    c0 = ctl_to.step(0.0, x)
    assert not c0.solver_ok and np.all(c0.motor_torque_nm == 0.0)  # no previous solution: zero torque
    ctl.cfg = dataclasses.replace(ctl.cfg, timeout_s=0.0)
    plan_next = ctl._U[0].copy()
    c1 = ctl.step(0.04, x)
    assert not c1.solver_ok and c1.info["status"].startswith("time-out")
    np.testing.assert_array_equal(c1.motor_torque_nm, plan_next)
    assert ctl.stats.timeouts == 1 and ctl.stats.fallbacks == 2


def test_malformed_obstacle_is_counted_and_ignored():
    sc = straight()
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    bad = ObstacleEvent("b", 0.0, float("nan"), 0.0, 1.6, 0.4, 0.5)
    neg = ObstacleEvent("n", 0.0, 10.0, 0.0, -1.0, 0.4, 0.5)
    cmd = ctl.step(0.0, sc.initial_state, [bad, neg])
    assert cmd.solver_ok and ctl.stats.bad_obstacle == 2 and ctl.planner.plans == {}


def test_short_closed_loop_tracks_a_straight_line():
    sc = straight(30.0, 1.0, 4.0)
    sc.initial_offset = (0.0, 0.02, 0.0)  # start 2 cm left of the line
    res = run_closed_loop(sc, PARAMS, ControllerConfig.preset("no1"), duration_s=4.0, plant="ideal")
    a = res.log.arrays()
    lateral = a["error"][:, 1]
    assert lateral[0] == pytest.approx(0.02, abs=1e-9)
    assert np.max(np.abs(lateral)) < 0.025  # never drifts away
    assert abs(lateral[-1]) < 0.6 * 0.02  # and is being corrected (torque vectoring only: steering is set)
    assert np.max(np.abs(np.rad2deg(a["error"][:, 2]))) < 1.0
    assert np.max(np.abs(a["error"][:, 0])) < 0.01
    # kept the reference speed of 1 m/s (the last logged state is the one at the last cycle, t = 3.98 s)
    assert a["x"][-1, 0] == pytest.approx(1.0 * a["t"][-1], abs=0.02)
    assert res.metrics["fallbacks"] == 0 and res.metrics["collisions"] == 0


def test_fallback_when_the_solver_raises():
    sc = straight()
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    ctl.step(0.0, sc.initial_state)
    plan_next = ctl._U[0].copy()

    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError("singular")

    ctl.solver.solve = broken
    cmd = ctl.step(0.02, sc.initial_state)
    assert not cmd.solver_ok and "LinAlgError" in cmd.info["status"]
    np.testing.assert_array_equal(cmd.motor_torque_nm, plan_next)
    assert ctl.stats.solver_failures == 1
