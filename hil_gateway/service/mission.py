"""The decide step's parts besides the controller: the mission clock, the controlled stop, the shut-down ramp.

docs/service.md, "Mission time", "Safe stop" and "Shut-down".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from hil_gateway.control.types import ControlCommand, LegState
from hil_gateway.service.supervisor import Mode, MotionObservation
from hil_gateway.world.obstacles import ObstacleEvent

SLIP_SPEED_FLOOR_MPS = 0.3  # slip (eq 8) is judged against at least this speed: at a crawl it means nothing
STANDSTILL_MPS = 0.05  # shut-down: at rest below this body and wheel-rim speed, m/s


class Controller(Protocol):
    """What the gateway steps once per running cycle: EventMpcController (or anything with its ``step``)."""

    def step(
        self, t_s: float, x: np.ndarray, obstacles: Sequence[ObstacleEvent] = (), legs: LegState | None = None
    ) -> ControlCommand: ...


class MissionClock:
    """The controller's (reference) time x*(t): advances one period per controller step, only while running.

    At the first controller step it starts where the reference reaches the robot's arc length
    (``controller.time_of_s``): the plant may roll while the nodes are being enabled, and starting the
    reference at t = 0 would leave the robot ahead of it. 0 when the controller has no time law.
    """

    def __init__(self, period_s: float, controller: Any, path: Any) -> None:
        self.period_s = float(period_s)
        self.controller = controller
        self.path = path
        self.t_s = 0.0  # mission time, s
        self.started = False
        self.consecutive_fallbacks = 0  # controller steps in a row without a valid plan
        self._resumes_seen = 0

    def command(
        self, x: np.ndarray, obstacles: Sequence[Any], legs: LegState | None, resumes: int
    ) -> tuple[float, ControlCommand]:
        """One controller step at the mission time: (mission time, command).

        ``resumes``: the supervisor's resume count; when it changed since the last step the robot was
        resumed after a safe stop, and the controller cold-starts from the measured state
        (``controller.reset``: reference re-aligned to where the robot is, warm start cleared).
        """
        t = self.step_time(x)
        if resumes != self._resumes_seen:
            self._resumes_seen = resumes
            reset = getattr(self.controller, "reset", None)
            if reset is not None:
                reset(t, x)
        return t, self.controller.step(t, x, obstacles, legs=legs)

    def controller_step(
        self, estimator: Any, now_s: float, obstacles: Sequence[Any], resumes: int
    ) -> tuple[float, ControlCommand]:
        """``command`` at the estimate of ``now_s`` (legs from the estimator's poses), then the clock
        advances one period: (mission time of the step, command). Counts ``consecutive_fallbacks``."""
        x, poses = estimator.state(now_s), estimator.poses
        legs = LegState(poses.track_m, poses.body_raise_m) if poses is not None else None
        t, cmd = self.command(x, obstacles, legs, resumes)
        self.consecutive_fallbacks = 0 if cmd.solver_ok else self.consecutive_fallbacks + 1
        self.advance()
        return t, cmd

    def step_time(self, x: np.ndarray) -> float:
        """The mission time for a controller step at state ``x``, s (aligns it at the first step)."""
        if not self.started:
            self.t_s = self.aligned_start(x)
            self.started = True
        return self.t_s

    def advance(self) -> None:
        """One controller step was taken."""
        self.t_s += self.period_s

    def arc_length_m(self, x: np.ndarray) -> float:
        """The robot's arc length along the path at state ``x``, m."""
        return float(self.path.project(float(x[0]), float(x[1]))[0])

    def robot_s_m(self, estimator: Any) -> float | None:
        """The robot's arc length along the path at the latest estimate, m (None before the first INS
        frame)."""
        return self.arc_length_m(estimator.state()) if estimator.has_ins else None

    def motion(
        self,
        running: bool,
        command: ControlCommand | None,
        estimator: Any,
        now_s: float,
        wheel_radius_m: float,
    ) -> MotionObservation | None:
        """``motion_observation`` at the estimate of ``now_s`` (arc length along this clock's path); None
        unless running with a command and an INS estimate (nothing to judge the motion by)."""
        if not (running and command is not None and estimator.has_ins):
            return None
        x, fallbacks = estimator.state(now_s), self.consecutive_fallbacks
        return motion_observation(command, x, self.arc_length_m(x), wheel_radius_m, fallbacks, estimator)

    def aligned_start(self, x: np.ndarray) -> float:
        """Mission time at which the reference reaches the robot's arc length, s (0 without a time law)."""
        time_of_s = getattr(self.controller, "time_of_s", None)
        if time_of_s is None:
            return 0.0
        s_m, _ = self.path.project(float(x[0]), float(x[1]))
        t0 = float(time_of_s(max(0.0, float(s_m))))
        return t0 if math.isfinite(t0) and t0 >= 0.0 else 0.0


def motion_observation(
    command: ControlCommand | None,
    x: np.ndarray,
    robot_s_m: float,
    wheel_radius_m: float,
    consecutive_fallbacks: int,
    estimator: Any,
) -> MotionObservation:
    """The supervisor's view of the motion under the MPC (service.supervisor.MotionObservation).

    Tracking error from the command (estimate vs reference), lag = the reference's arc length minus the
    robot's, slip of each wheel from the estimate (eq 8: (w r - vx) / max(w r, vx), with the speed floored
    at SLIP_SPEED_FLOOR_MPS), the estimator's own health and position standard deviation.
    """
    err = command.tracking_error if command is not None else np.full(3, math.nan)
    s_ref = command.info.get("s_ref_m", math.nan) if command is not None else math.nan
    rim = np.asarray(x[6:10], float) * wheel_radius_m
    vx = float(x[3])
    slip = np.abs(rim - vx) / np.maximum(np.maximum(np.abs(rim), abs(vx)), SLIP_SPEED_FLOOR_MPS)
    return MotionObservation(
        position_error_m=float(math.hypot(err[0], err[1])),
        yaw_error_rad=float(err[2]),
        lag_m=float(s_ref) - robot_s_m,
        max_abs_slip=float(np.max(slip)) if np.all(np.isfinite(slip)) else math.nan,
        consecutive_fallbacks=consecutive_fallbacks,
        position_std_m=float(estimator.position_std_m),
        estimate_ok=bool(estimator.healthy),
    )


def at_rest(x: np.ndarray, wheel_radius_m: float) -> bool:
    """Body and every wheel rim slower than STANDSTILL_MPS."""
    rim = np.abs(np.asarray(x[6:10], float)) * wheel_radius_m
    return bool(math.hypot(float(x[3]), float(x[4])) < STANDSTILL_MPS and np.all(rim < STANDSTILL_MPS))


def brake_torque(
    wheel_speed_radps: np.ndarray, usable: Sequence[bool], gain_nm_per_radps: float, limit_nm: float
) -> np.ndarray:
    """Controlled stop: u_i = -k w_i bounded by the limit on every usable drive, else zero, N m.

    ``usable``: per drive, its feedback is fresh and it is not faulted (a faulted or silent drive would
    not apply the torque anyway; the others keep braking, so the robot stops even when one drive is lost).
    """
    u = np.zeros(4)
    if gain_nm_per_radps == 0.0:
        return u
    for i in range(4):
        if usable[i]:
            u[i] = float(np.clip(-gain_nm_per_radps * wheel_speed_radps[i], -limit_nm, limit_nm))
    return u


def stop_torque(
    mode: Mode,
    now_s: float,
    estimator: Any,
    usable: Sequence[bool],
    cfg: Any,
    ramp: ShutdownRamp,
    wheel_radius_m: float,
) -> tuple[np.ndarray, bool]:
    """Torque of a safe stop (``brake_torque`` with the ``[service]`` gain and limit ``cfg``) or of a
    shut-down (``ramp`` on that brake torque), zero in any other mode, N m, and whether to disable the
    drives now."""
    if mode not in (Mode.SHUTDOWN, Mode.SAFE_STOP):
        return np.zeros(4), False
    w = estimator.wheel_speed_radps
    u = brake_torque(w, usable, cfg.brake_gain_nm_per_radps, cfg.brake_torque_max_nm)
    if mode is not Mode.SHUTDOWN:
        return u, False
    resting = estimator.has_ins and at_rest(estimator.state(now_s), wheel_radius_m)
    return ramp.torque(now_s, u, resting)


class ShutdownRamp:
    """Shut-down in closed loop: the drives brake (``brake_torque`` on the measured wheel speeds) until the
    robot is at rest (``at_rest``) or ``brake_max_s`` has passed, then they are disabled; done when every
    node confirms, or ``CONFIRM_S`` after the disable without every confirmation.

    (The first pipeline ramped the last MPC torque to zero open loop: a robot moving at speed then rolled
    on, or backwards on a slope, while the drives were disabled.)
    """

    CONFIRM_S = 1.0  # after the disable, wait this long for the nodes to confirm, s

    def __init__(self, brake_max_s: float) -> None:
        self.brake_max_s = float(brake_max_s)
        self.start_s: float | None = None
        self.disable_s: float | None = None

    def torque(self, now_s: float, brake_nm: np.ndarray, resting: bool) -> tuple[np.ndarray, bool]:
        """Torque at ``now_s`` (``brake_nm`` until at rest), N m, and whether to disable the drives now."""
        if self.start_s is None:
            self.start_s = now_s
        if self.disable_s is None and (resting or now_s - self.start_s >= self.brake_max_s):
            self.disable_s = now_s
        if self.disable_s is not None:
            return np.zeros(4), True
        return np.asarray(brake_nm, float), False

    def done(self, now_s: float, disabled: bool) -> bool:
        """Finished: disabled, or ``CONFIRM_S`` past the disable without every node confirming."""
        if self.disable_s is None:
            return False
        return disabled or now_s - self.disable_s > self.CONFIRM_S
