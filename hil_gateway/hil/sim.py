"""Closed-loop simulation without CAN: EventMpcController driving the plant emulator's physics.

Each control period (dt_s = 20 ms): perception from the scenario's world (``visible_obstacles``, at the
plant's true pose), one controller step, torques to the drives, leg IK targets to the cylinders, then the
plant integrates the period at 1 kHz. The plant is ``plant_emulator``'s, with a plant profile
(``plant_emulator.profile``) applied; what the controller is given depends on the profile's ``[sim] io``:

- ``direct`` (``ideal``): the plant's true state; the torques act at once (the sim before profiles).
- ``emulated`` (``bitnaza``): the emulator's own device models (``plant_emulator.devices.PlantDevices``:
  drive torque loops, encoders, cylinders, the SPAN INS with its errors and latency), their outputs
  through the CAN codec's resolution into the gateway's estimator (``service.feedback.make_estimator``)
  (``hil_gateway.hil.sensor_link``), as ``hil-gateway demo`` does over CAN. The mission (reference) time
  starts at the first INS solution, aligned to the robot's arc length as the gateway does.

The metrics are measured on the plant's true pose in both cases.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from hil_gateway.can.config import load_can_config
from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.controller import EventMpcController
from hil_gateway.control.legs import LegTargets
from hil_gateway.control.types import LegState
from hil_gateway.estimation.gnss_clock import GnssClock
from hil_gateway.hil.report import RunLog, completion_metrics, compute_metrics
from hil_gateway.hil.sensor_link import CanFeedback
from hil_gateway.model.params import RobotParams
from hil_gateway.service.feedback import make_estimator
from hil_gateway.service.mission import MissionClock
from hil_gateway.world.geodesy import EnuOrigin
from hil_gateway.world.scenario import Scenario
from plant_emulator.devices import PlantDevices, plant_models
from plant_emulator.ins import InsErrors
from plant_emulator.physics import PhysicsOptions, PlantPhysics
from plant_emulator.profile import PlantProfile, load_plant_profile

STARTUP_MARGIN_S = 1.0
"""Emulated I/O: plant time allowed beyond the duration for the first INS solution to arrive, s."""


@dataclass
class TrueTrajectory:
    """The plant's true trajectory after each control period (for ``report.completion_metrics``)."""

    t_s: list[float] = dataclasses.field(default_factory=list)
    s_m: list[float] = dataclasses.field(default_factory=list)
    speed_mps: list[float] = dataclasses.field(default_factory=list)
    slip: list[float] = dataclasses.field(default_factory=list)

    def sample(self, physics: PlantPhysics) -> None:
        self.t_s.append(physics.t_s)
        self.s_m.append(physics.s_m)
        self.speed_mps.append(float(np.hypot(physics.state[3], physics.state[4])))
        self.slip.append(physics.take_window_slip())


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
    plant: PlantProfile | str | None = None,
    seed: int = 0,
    estimator_kind: str = "kalman",
    initial_state: np.ndarray | None = None,
    measured_legs: bool = True,
) -> SimResult:
    """Simulate the scenario in closed loop; returns the log and the metrics (see report.compute_metrics).

    ``plant``: the plant profile (object, shipped name or file; None: ``DEFAULT_PLANT_PROFILE``),
    ``seed`` the run's seed for its random models. ``plant_params`` / ``plant_surface`` give the plant
    other base parameters or another road surface than the controller's model (the profile's mismatch is
    applied on top). ``estimator_kind``: the gateway's ``[service] estimator`` for the emulated
    sensor path ("kalman" or "raw"). ``initial_state``: the plant's state at t = 0 (default: the
    scenario's, on the reference at its initial speed). ``measured_legs``: hand the controller the leg
    pose (direct: the plant's; emulated: the estimator's from the cylinder feedback) as the gateway does;
    else None (the planned pose).
    """
    profile = plant if isinstance(plant, PlantProfile) else load_plant_profile(plant)
    cfg = config or ControllerConfig.preset(scenario.controller)
    ctl = controller or EventMpcController(cfg, params, scenario)
    plant_scenario = (
        scenario if plant_surface is None else dataclasses.replace(scenario, surface=plant_surface)
    )
    base = plant_params or params
    log = RunLog(
        scenario=scenario.name, controller=cfg.name, solver=cfg.solver, wheel_radius_m=params.wheel_radius_m
    )
    truth = TrueTrajectory()
    dt = cfg.dt_s
    duration = duration_s if duration_s is not None else scenario.duration_s
    legs = LegTargets(params)
    diverged = ""
    wall0 = time.perf_counter()
    if profile.sim.io == "direct":
        physics = PlantPhysics(
            profile.plant_params(base),
            plant_scenario,
            options=PhysicsOptions(cylinder_time_constant_s=profile.cylinder.time_constant_s),
            initial_state=initial_state,
        )
        summary = profile.summary(seed, InsErrors())  # the controller sees the true state: no INS errors
        n_cycles = int(round(duration / dt))
        for k in range(n_cycles):
            t = k * dt
            x = physics.state.copy()
            obstacles = scenario.visible_obstacles(x[0], x[1], x[2], t)
            leg_state = LegState(physics.track_m, physics.body_raise_m) if measured_legs else None
            cmd = ctl.step(t, x, obstacles, legs=leg_state)
            log.add(t, x, cmd, track_actual_m=physics.track_m, slip=physics.max_abs_slip)
            physics.set_motor_torque(cmd.motor_torque_nm)
            physics.set_cylinder_targets(legs.elongations(cmd))
            try:
                physics.advance(dt)
            except RuntimeError as e:  # the plant diverged: stop the run and report it
                diverged = str(e)
                break
            truth.sample(physics)
        feedback_errors: dict = {}
    else:
        can_cfg = load_can_config()
        origin = EnuOrigin(*scenario.origin)
        models = plant_models(base, profile, seed, can_cfg, origin)  # the emulator's default settings
        summary = models.summary()
        devices = PlantDevices(models, plant_scenario, initial_state=initial_state)
        physics = devices.physics
        # the gateway's estimator, configured as on the robot: the INS's datasheet latency (the profile's
        # nominal figure, not this seed's draw) and position accuracy
        estimator = make_estimator(scenario, params.track_nominal_m, estimator_kind)
        link = CanFeedback(estimator, can_cfg, params, GnssClock(latency_floor_s=models.ins.errors.latency_s))
        delivered: list = []
        mission_t: float | None = None
        clock = MissionClock(dt, ctl, scenario.path)
        max_cycles = int(round((duration + STARTUP_MARGIN_S) / dt))
        for _ in range(max_cycles):
            if mission_t is not None and mission_t >= duration - 1e-9:
                break
            now = devices.t_s
            for _t, name, sol in delivered:  # read in this cycle, as the gateway's collect()
                if name == "inspvacmp":
                    link.ins(sol, now)
            link.wheels(devices.wheel_feedback(now))
            link.cylinders(devices.cylinder_positions_m)
            torque, targets = np.zeros(4), None
            if estimator.has_ins:
                x = estimator.state(now)
                x_true = physics.state.copy()
                if mission_t is None:
                    mission_t = clock.aligned_start(x)
                obstacles = scenario.visible_obstacles(x_true[0], x_true[1], x_true[2], mission_t)
                poses = estimator.poses
                leg_state = (
                    LegState(poses.track_m, poses.body_raise_m)
                    if measured_legs and poses is not None
                    else None
                )
                cmd = ctl.step(mission_t, x, obstacles, legs=leg_state)
                log.add(
                    mission_t,
                    x_true,
                    cmd,
                    track_actual_m=physics.track_m,
                    slip=physics.max_abs_slip,
                    measured=x,
                    measured_std=_std_xy_yaw(estimator),
                )
                torque, targets = cmd.motor_torque_nm, legs.elongations(cmd)
                mission_t += dt
            devices.command(torque, targets)
            estimator.on_torque(torque, now)
            try:
                delivered = devices.advance(dt)
            except RuntimeError as e:
                diverged = str(e)
                break
            if mission_t is not None:
                truth.sample(physics)
        feedback_errors = dict(link.errors)
    wall = time.perf_counter() - wall0
    return _result(
        log,
        ctl,
        physics,
        scenario,
        plant_scenario,
        dt,
        diverged,
        wall,
        summary,
        feedback_errors,
        truth,
    )


def _std_xy_yaw(estimator) -> np.ndarray | None:
    """1-sigma of the estimate's X, Y (m) and yaw (rad) from the estimator's covariance (None: none)."""
    cov = getattr(estimator, "covariance", None)
    if cov is None:
        return None
    d = np.diag(np.asarray(cov, float))[:3]
    return np.sqrt(np.clip(d, 0.0, None))


def _result(
    log: RunLog,
    ctl: EventMpcController,
    physics: PlantPhysics,
    scenario: Scenario,
    plant_scenario: Scenario,
    dt: float,
    diverged: str,
    wall: float,
    plant_summary: dict,
    feedback_errors: dict,
    truth: TrueTrajectory,
) -> SimResult:
    s_end, _ = scenario.path.project(physics.state[0], physics.state[1])
    end = completion_metrics(truth.t_s, truth.s_m, truth.speed_mps, truth.slip, scenario.path.length_m)
    completed = bool(end.pop("completed")) and not diverged
    metrics = compute_metrics(
        log,
        scenario,
        completed,
        dt,
        collisions=int(physics.collisions),
        contacts=[f"{c.obstacle_id}:{c.part}@{c.t_s:.2f}s" for c in physics.contacts],
        max_abs_slip=float(physics.max_abs_slip),
        leg_binds=int(physics.leg_binds),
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
            "mass_kg": float(physics.params.mass_kg),
        },
        plant=plant_summary,
        errors_measured_on="plant",
        feedback_errors=feedback_errors,
    )
    return SimResult(log=log, metrics=metrics, controller=ctl, wall_s=wall)
