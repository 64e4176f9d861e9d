"""The decide step's parts besides the controller: the mission clock, the controlled stop, the shut-down ramp.

docs/service.md, "Mission time", "Safe stop" and "Shut-down".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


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

    def aligned_start(self, x: np.ndarray) -> float:
        """Mission time at which the reference reaches the robot's arc length, s (0 without a time law)."""
        time_of_s = getattr(self.controller, "time_of_s", None)
        if time_of_s is None:
            return 0.0
        s_m, _ = self.path.project(float(x[0]), float(x[1]))
        t0 = float(time_of_s(max(0.0, float(s_m))))
        return t0 if math.isfinite(t0) and t0 >= 0.0 else 0.0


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


class ShutdownRamp:
    """Shut-down: the torque ramps linearly from its last value to zero over ``ramp_s``, then the drives
    are disabled; done when every node confirms, or 1 s after the ramp without every confirmation."""

    CONFIRM_S = 1.0  # after the ramp, wait this long for the nodes to confirm, s

    def __init__(self, ramp_s: float) -> None:
        self.ramp_s = float(ramp_s)
        self.start_s: float | None = None
        self._from_nm = np.zeros(4)

    def torque(self, now_s: float, last_torque_nm: np.ndarray) -> tuple[np.ndarray, bool]:
        """Torque at ``now_s`` (the ramp starts at the first call, from ``last_torque_nm``), N m, and
        whether the ramp has reached zero (time to disable)."""
        if self.start_s is None:
            self.start_s = now_s
            self._from_nm = np.asarray(last_torque_nm, float).copy()
        frac = max(0.0, 1.0 - (now_s - self.start_s) / self.ramp_s)
        return self._from_nm * frac, frac == 0.0

    def done(self, now_s: float, disabled: bool) -> bool:
        """Finished: disabled, or ``CONFIRM_S`` past the ramp without every node confirming."""
        if self.start_s is None:
            return False
        return disabled or now_s - self.start_s > self.ramp_s + self.CONFIRM_S
