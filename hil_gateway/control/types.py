"""The controller's output: one ControlCommand per step (state in, command out)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ControlCommand:
    """What one controller step decides (state in, command out).

    Attributes:
        motor_torque_nm: (4,) motor torque commands, N m at the motor shaft, wheels W1..W4 (eq 5, 15).
        steering_rad: (4,) wheel steering angles delta_i (eqs 1-2).
        track_m: planned track width d, m.
        body_raise_m: planned body raise above nominal clearance, m (>= 0).
        gamma: event trigger Gamma(t) (eq 9), 0 or 1.
        behaviour: name of the active behaviour alpha_i ("track", "widen", "raise", "restore", ...).
        solve_s: wall time the solver took this cycle, s.
        solver_ok: False when the command is the shifted previous solution (fallback).
        tracking_error: (3,) e = x - x* for [X (m), Y (m), yaw (rad)].
        info: free-form diagnostics (solver status, iterations, ...).
    """

    motor_torque_nm: np.ndarray
    steering_rad: np.ndarray
    track_m: float
    body_raise_m: float
    gamma: int
    behaviour: str
    solve_s: float
    solver_ok: bool
    tracking_error: np.ndarray
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class LegState:
    """The legs' measured pose, as the service knows it from the cylinder positions (forward kinematics).

    Attributes:
        track_m: measured track width d (wheel centre to centre), m.
        body_raise_m: measured body raise above the nominal clearance, m.
    """

    track_m: float
    body_raise_m: float
