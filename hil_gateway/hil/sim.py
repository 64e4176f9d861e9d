"""Closed-loop simulation without CAN: EventMpcController driving plant_emulator.physics.PlantPhysics.

Each control period (dt_s = 20 ms): perception from the scenario's world (``visible_obstacles``), one
controller step on the plant's state and its measured leg pose (track, body raise), torques to the
drives, leg IK targets to the cylinders, then the plant integrates the period at 1 kHz. The same plant is
used by the CAN demo. ``completed`` and the other end-of-run keys come from the plant's true trajectory
(``report.completion_metrics``, shared with the demo).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.controller import EventMpcController
from hil_gateway.control.legs import LegTargets
from hil_gateway.control.types import LegState
from hil_gateway.hil.report import RunLog, completion_metrics, compute_metrics
from hil_gateway.model.params import RobotParams
from hil_gateway.world.scenario import Scenario


@dataclass
class SimResult:
    """Outcome of a closed-loop run."""

    log: RunLog
    metrics: dict
    controller: EventMpcController
    wall_s: float


def run_closed_loop(
    scenario: Scenario,
    params: RobotParams,
    config: ControllerConfig | None = None,
    duration_s: float | None = None,
    controller: EventMpcController | None = None,
    plant_params: RobotParams | None = None,
    plant_surface: str | None = None,
    initial_state: np.ndarray | None = None,
    measured_legs: bool = True,
) -> SimResult:
    """Simulate the scenario in closed loop; returns the log and the metrics (see report.compute_metrics).

    ``plant_params`` / ``plant_surface`` give the plant other parameters or another road surface than
    the controller's model (model-mismatch runs); by default the plant has the controller's.
    ``initial_state``: the plant's state at t = 0 (default: the scenario's, on the reference at its
    initial speed). ``measured_legs``: hand the controller the plant's leg pose (else None: the planned
    pose).
    """
    from plant_emulator.physics import PlantPhysics

    cfg = config or ControllerConfig.preset(scenario.controller)
    ctl = controller or EventMpcController(cfg, params, scenario)
    plant_scenario = (
        scenario if plant_surface is None else dataclasses.replace(scenario, surface=plant_surface)
    )
    plant = PlantPhysics(plant_params or params, plant_scenario, initial_state=initial_state)
    legs = LegTargets(params)
    log = RunLog(scenario=scenario.name, controller=cfg.name, solver=cfg.solver)
    dt = cfg.dt_s
    n_cycles = int(round((duration_s if duration_s is not None else scenario.duration_s) / dt))
    diverged = ""
    true_t, true_s, true_v, true_slip = [], [], [], []  # the plant's true trajectory after each period
    wall0 = time.perf_counter()
    for k in range(n_cycles):
        t = k * dt
        x = plant.state.copy()
        obstacles = scenario.visible_obstacles(x[0], x[1], x[2], t)
        leg_state = LegState(plant.track_m, plant.body_raise_m) if measured_legs else None
        cmd = ctl.step(t, x, obstacles, legs=leg_state)
        log.add(t, x, cmd, track_actual_m=plant.track_m, slip=plant.max_abs_slip)
        plant.set_motor_torque(cmd.motor_torque_nm)
        plant.set_cylinder_targets(legs.elongations(cmd))
        try:
            plant.advance(dt)
        except RuntimeError as e:  # the plant diverged: stop the run and report it
            diverged = str(e)
            break
        true_t.append(plant.t_s)
        true_s.append(plant.s_m)
        true_v.append(float(np.hypot(plant.state[3], plant.state[4])))
        true_slip.append(plant.take_window_slip())
    wall = time.perf_counter() - wall0
    s_end, _ = scenario.path.project(plant.state[0], plant.state[1])
    end = completion_metrics(true_t, true_s, true_v, true_slip, scenario.path.length_m)
    completed = bool(end.pop("completed")) and not diverged
    metrics = compute_metrics(
        log,
        scenario,
        completed,
        dt,
        collisions=int(plant.collisions),
        contacts=[f"{c.obstacle_id}:{c.part}@{c.t_s:.2f}s" for c in plant.contacts],
        max_abs_slip=float(plant.max_abs_slip),
        leg_binds=int(plant.leg_binds),
        final_s_m=float(s_end),
        path_length_m=float(scenario.path.length_m),
        diverged=diverged,
        wall_s=wall,
        **end,
        controller_stats={
            "retimes": ctl.stats.retimes,
            "lag_exceeded": ctl.stats.lag_exceeded,
            "max_lag_m": ctl.stats.max_lag_m,
            "stop_overruns": ctl.stats.stop_overruns,
            "bad_state": ctl.stats.bad_state,
            "bad_obstacle": ctl.stats.bad_obstacle,
            "solver_failures": ctl.stats.solver_failures,
            "timeouts": ctl.stats.timeouts,
            "stale_state": ctl.stats.stale_state,
            "zero_torque": ctl.stats.zero_torque,
        },
        decisions={pid: p.decision for pid, p in ctl.planner.plans.items()},
        max_abs_torque_nm=float(np.max(np.abs(log.arrays()["u"]))) if log.rows else 0.0,
        plant_mismatch={
            "surface": plant_scenario.surface,
            "mass_kg": float((plant_params or params).mass_kg),
        },
    )
    return SimResult(log=log, metrics=metrics, controller=ctl, wall_s=wall)
