"""Emulated electric cylinder: CiA 402 drive in cyclic synchronous position mode (6 per leg, 24 in all).

The kinematics (follow the target at the velocity limit, stop at the stroke limits) is the vectorised
:func:`follow_target`, which the plant physics runs for all 24 cylinders each step; :class:`CylinderDrive`
is the node's communication side: state machine, target latch, RPDO timeout, TPDO values (SI: m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil_gateway.can.cia402 import Cia402State, EmcyCode, ModeOfOperation, NmtState
from plant_emulator.cia402 import Cia402StateMachine, NmtStateMachine, SyncRpdoNode

SETTLED_M = 1e-7
"""A cylinder with a position loop within this of its goal is there, m (0.1 um, a tenth of the encoder
increment)."""


@dataclass(frozen=True)
class CylinderConfig:
    """Parameters of one electric cylinder.

    Attributes:
        velocity_limit_m_s: maximum stroke speed, m/s (assumed, see docs/plant-emulator.md).
        stroke_min_m, stroke_max_m: elongation limits relative to the cylinder's zero, m.
        position_resolution_m: resolution of the reported position actual, m (one encoder increment).
        rpdo_timeout_s: an enabled cylinder that receives no RPDO for this long faults and holds.
        target_window_m: |target - actual| below this sets statusword bit 10 "target reached".
    """

    velocity_limit_m_s: float = 0.05
    stroke_min_m: float = -0.05
    stroke_max_m: float = 0.05
    position_resolution_m: float = 1e-5
    rpdo_timeout_s: float = 0.1
    target_window_m: float = 1e-4

    def __post_init__(self) -> None:
        if not self.velocity_limit_m_s > 0:
            raise ValueError(f"velocity_limit_m_s must be > 0, got {self.velocity_limit_m_s}")
        if not self.stroke_max_m > self.stroke_min_m:
            raise ValueError(
                f"stroke_max_m ({self.stroke_max_m}) must exceed stroke_min_m ({self.stroke_min_m})"
            )
        if not self.position_resolution_m > 0:
            raise ValueError(f"position_resolution_m must be > 0, got {self.position_resolution_m}")
        if not self.rpdo_timeout_s > 0:
            raise ValueError(f"rpdo_timeout_s must be > 0, got {self.rpdo_timeout_s}")


def follow_target(
    position_m: np.ndarray,
    target_m: np.ndarray,
    dt_s: float,
    velocity_limit_m_s: float | np.ndarray,
    stroke_min_m: float | np.ndarray,
    stroke_max_m: float | np.ndarray,
    time_constant_s: float = 0.0,
) -> np.ndarray:
    """New cylinder positions after ``dt_s``: move towards the target clamped to the stroke.

    ``time_constant_s`` = 0: at most ``velocity_limit_m_s * dt_s`` per step (a trapezoid without
    acceleration limit). ``time_constant_s`` = tau > 0: a proportional position loop, velocity
    e / tau for the remaining error e, saturated at the velocity limit; the step is the exact solution
    for a goal held over ``dt_s`` (at the limit until |e| = v tau, then e decays as exp(-t / tau)).
    """
    goal = np.clip(target_m, stroke_min_m, stroke_max_m)
    v = np.asarray(velocity_limit_m_s)
    if time_constant_s <= 0.0:
        step = v * dt_s
        return np.clip(position_m + np.clip(goal - position_m, -step, step), stroke_min_m, stroke_max_m)
    err = goal - position_m
    mag = np.abs(err)
    t_sat = np.clip((mag - v * time_constant_s) / v, 0.0, dt_s)  # time spent at the velocity limit
    mag_left = (mag - v * t_sat) * np.exp(-(dt_s - t_sat) / time_constant_s)
    mag_left = np.where(mag_left < SETTLED_M, 0.0, mag_left)  # settled: stop (no endless leg updates)
    return np.clip(goal - np.sign(err) * mag_left, stroke_min_m, stroke_max_m)


@dataclass(frozen=True)
class CylinderTpdo:
    """What a cylinder's TPDO carries: statusword and position actual (m, quantised)."""

    statusword: int
    position_actual_m: float


@dataclass
class CylinderDrive(SyncRpdoNode):
    """Communication side of one cylinder (leg 1..4, cylinder 1..6).

    ``target_m`` is what the physics should follow: the commanded position while OPERATION ENABLED, else
    the position held when the drive left OPERATION ENABLED (a cylinder holds, it does not fall).
    """

    node_id: int
    leg: int
    index: int
    config: CylinderConfig = field(default_factory=CylinderConfig)
    sm: Cia402StateMachine = field(default_factory=Cia402StateMachine)
    nmt: NmtStateMachine = field(init=False)
    commanded_m: float | None = None
    hold_m: float = 0.0
    faults: int = 0
    emcy_queue: list[int] = field(default_factory=list)  # error codes of EMCY frames still to be sent
    _pending: tuple[int, float] | None = None
    _last_rx_s: float | None = None
    # mode of operation (0x6060): the position set-point is followed in cyclic synchronous position mode
    # only (the mode the emulator models); in any other mode the cylinder holds
    mode_of_operation: int = ModeOfOperation.CYCLIC_SYNC_POSITION

    def receive_rpdo(self, controlword: int, target_position_m: float, now_s: float) -> bool:
        """Buffer an RPDO (controlword 0x6040, target position 0x607A in m). Ignored unless operational."""
        return self._buffer_rpdo(controlword, target_position_m, now_s)

    def sync(self, actual_m: float) -> None:
        """A SYNC arrived: the buffered RPDO takes effect. ``actual_m`` is the cylinder's position now."""
        was_enabled = self.sm.operation_enabled
        target = self._apply_pending()
        csp = self.mode_of_operation == ModeOfOperation.CYCLIC_SYNC_POSITION
        if target is not None and self.sm.operation_enabled and csp:
            self.commanded_m = target
        if not (self.sm.operation_enabled and csp):
            if was_enabled or self.commanded_m is not None:
                self.hold_m = actual_m
            self.commanded_m = None

    def nmt_command(self, command: int, target_node: int) -> None:
        """Apply an NMT command; a reset returns the cylinder to its power-on state (holding)."""
        if self.nmt.apply(command, target_node):
            self.sm.reset()
            self.commanded_m = None
            self._pending = None
            self._last_rx_s = None

    def check_timeout(self, now_s: float, actual_m: float) -> bool:
        """Fault (and hold ``actual_m``) if enabled and no RPDO came for ``rpdo_timeout_s``."""
        if self._rpdo_timed_out(now_s, self.config.rpdo_timeout_s):
            self.fault(EmcyCode.RPDO_TIMEOUT, actual_m)
            return True
        return False

    def fault(self, error_code: int, actual_m: float) -> None:
        """Enter FAULT and hold ``actual_m`` (EMCY queued)."""
        if self.sm.state is not Cia402State.FAULT:
            self.emcy_queue.append(error_code)
            self.sm.raise_fault(error_code)
            self.hold_m = actual_m
            self.commanded_m = None
            self._last_rx_s = None
            self.faults += 1

    @property
    def target_m(self) -> float:
        """Position the physics makes this cylinder follow, m."""
        return self.commanded_m if self.commanded_m is not None else self.hold_m

    def sample(self, actual_m: float) -> CylinderTpdo:
        """TPDO values for the cylinder at ``actual_m``: quantised position, target reached / limit bits."""
        cfg = self.config
        q = cfg.position_resolution_m
        quantised = math.floor(actual_m / q + 0.5) * q
        target = self.target_m
        limited = self.commanded_m is not None and not (
            cfg.stroke_min_m <= self.commanded_m <= cfg.stroke_max_m
        )
        clamped = min(max(target, cfg.stroke_min_m), cfg.stroke_max_m)
        reached = abs(clamped - actual_m) < cfg.target_window_m
        return CylinderTpdo(
            statusword=self.sm.statusword(target_reached=reached, internal_limit=limited),
            position_actual_m=quantised,
        )

    @property
    def heartbeat_state(self) -> NmtState:
        """NMT state byte for the heartbeat."""
        return self.nmt.state
