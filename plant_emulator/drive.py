"""Emulated wheel drive: CiA 402 servo drive in cyclic synchronous torque mode (one per wheel).

Pure logic: the emulator feeds received RPDOs, SYNCs and the wheel speed the physics computes; the drive
decides the torque the motor actually produces and what its TPDOs report (SI units: N m, rad, rad/s, at the
motor shaft; the CAN codec converts to per mille / increments).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil_gateway.can.cia402 import Cia402State, EmcyCode, ModeOfOperation, NmtState
from hil_gateway.tomlconf import Checks
from plant_emulator.cia402 import Cia402StateMachine, NmtStateMachine, SyncRpdoNode


@dataclass(frozen=True)
class DriveConfig:
    """Parameters of one emulated wheel drive.

    Attributes:
        max_torque_nm: torque saturation at the motor shaft, N m (U = [-10, 10] of eq 15).
        torque_rate_limit_nm_per_s: slew rate of the produced torque, N m/s (assumed, see docs).
        encoder_counts_per_rev: position resolution of the motor encoder, increments per motor revolution.
        gear_ratio: motor revolutions per wheel revolution (Table 1: 40:1).
        rpdo_timeout_s: an enabled drive that receives no RPDO for this long faults (CiA 301 code 0x8250).
        torque_time_constant_s: first-order lag of the produced torque behind the slewed set-point (the
            torque loop), s; 0: none (the torque is the slewed set-point).
        torque_ripple_fraction: relative amplitude a of the torque ripple T (1 + a sin(n theta + phi)),
            theta the motor angle; 0: none.
        torque_ripple_per_rev: ripple cycles n per motor revolution.
    """

    max_torque_nm: float = 10.0
    torque_rate_limit_nm_per_s: float = 1000.0
    encoder_counts_per_rev: int = 16384
    gear_ratio: float = 40.0
    rpdo_timeout_s: float = 0.1
    torque_time_constant_s: float = 0.0
    torque_ripple_fraction: float = 0.0
    torque_ripple_per_rev: int = 1

    def __post_init__(self) -> None:
        c = Checks("drive")
        for name in ("max_torque_nm", "torque_rate_limit_nm_per_s", "gear_ratio", "rpdo_timeout_s"):
            c.check_number(name, getattr(self, name), gt=0.0, finite=False)
        c.check_integer("encoder_counts_per_rev", self.encoder_counts_per_rev, ge=1)
        c.check_number("torque_time_constant_s", self.torque_time_constant_s, ge=0.0, finite=False)
        c.check_number("torque_ripple_fraction", self.torque_ripple_fraction, ge=0.0, lt=1.0)
        c.check_integer("torque_ripple_per_rev", self.torque_ripple_per_rev, ge=1)


@dataclass(frozen=True)
class DriveTpdo:
    """What a drive's TPDOs carry, SI units at the motor shaft (already quantised like the encoder)."""

    statusword: int
    torque_actual_nm: float
    velocity_actual_rad_s: float
    position_actual_rad: float
    position_counts: int
    gear_ratio: float

    @property
    def wheel_speed_rad_s(self) -> float:
        """Velocity actual converted to the wheel, rad/s."""
        return self.velocity_actual_rad_s / self.gear_ratio

    @property
    def wheel_angle_rad(self) -> float:
        """Position actual converted to the wheel, rad (not wrapped)."""
        return self.position_actual_rad / self.gear_ratio


@dataclass
class WheelDrive(SyncRpdoNode):
    """One CiA 402 torque drive.

    Life cycle per control period: :meth:`receive_rpdo` (any time; buffered), :meth:`sync` (a SYNC arrived:
    the buffered RPDO takes effect, as CiA 301 synchronous RPDOs do), then every physics step
    :meth:`update` (torque) and :meth:`rotate` (encoder), and :meth:`sample` when the TPDOs are due.
    """

    node_id: int
    config: DriveConfig = field(default_factory=DriveConfig)
    sm: Cia402StateMachine = field(default_factory=Cia402StateMachine)
    nmt: NmtStateMachine = field(init=False)
    target_torque_nm: float = 0.0
    torque_actual_nm: float = 0.0
    motor_angle_rad: float = 0.0
    faults: int = 0
    emcy_queue: list[int] = field(default_factory=list)  # error codes of EMCY frames still to be sent
    _pending: tuple[int, float] | None = None
    _last_rx_s: float | None = None
    _prev_sample: tuple[float, int] | None = None
    ripple_phase_rad: float = 0.0  # phase phi of the torque ripple (drawn per drive from the run's seed)
    torque_reference_nm: float = 0.0  # slewed set-point the torque loop follows (with a torque lag)
    # mode of operation (0x6060): the torque set-point is followed in cyclic synchronous torque mode only
    # (the mode the emulator models); in any other mode an enabled drive holds zero torque
    mode_of_operation: int = ModeOfOperation.CYCLIC_SYNC_TORQUE

    # --- communication -------------------------------------------------------------------------------------
    def receive_rpdo(self, controlword: int, target_torque_nm: float, now_s: float) -> bool:
        """Buffer an RPDO (controlword 0x6040, target torque 0x6071, N m). Ignored unless NMT operational."""
        return self._buffer_rpdo(controlword, target_torque_nm, now_s)

    def sync(self) -> None:
        """A SYNC arrived: the buffered RPDO takes effect."""
        torque = self._apply_pending()
        if torque is not None:
            cst = self.mode_of_operation == ModeOfOperation.CYCLIC_SYNC_TORQUE
            self.target_torque_nm = torque if cst else 0.0

    def nmt_command(self, command: int, target_node: int) -> None:
        """Apply an NMT command; a reset returns the drive to power-on state."""
        if self.nmt.apply(command, target_node):
            self.sm.reset()
            self.target_torque_nm = 0.0
            self.torque_actual_nm = 0.0
            self._pending = None
            self._last_rx_s = None

    # --- behaviour -----------------------------------------------------------------------------------------
    def check_timeout(self, now_s: float) -> bool:
        """Fault the drive if enabled and no RPDO arrived for ``rpdo_timeout_s``. True when it faulted."""
        if self._rpdo_timed_out(now_s, self.config.rpdo_timeout_s):
            self.fault(EmcyCode.RPDO_TIMEOUT)
            return True
        return False

    def fault(self, error_code: int) -> None:
        """Enter FAULT: the power stage switches off, the torque drops to zero at once (EMCY queued)."""
        if self.sm.state is not Cia402State.FAULT:
            self.emcy_queue.append(error_code)
        self.sm.raise_fault(error_code)
        self.torque_actual_nm = 0.0
        self.target_torque_nm = 0.0
        self._last_rx_s = None
        self.faults += 1

    def update(self, dt_s: float, motor_angle_rad: float | None = None) -> float:
        """Advance the drive's torque by ``dt_s``: the motor torque produced during this step, N m
        (:meth:`update_steps` for one step at ``motor_angle_rad``, default: the encoder's angle)."""
        theta = self.motor_angle_rad if motor_angle_rad is None else motor_angle_rad
        return self.update_steps(dt_s, 1, theta, 0.0)[0]

    def update_steps(
        self, dt_s: float, n_steps: int, motor_angle_rad: float, motor_speed_rad_s: float
    ) -> list[float]:
        """Advance the drive's torque by ``n_steps`` steps of ``dt_s``: the motor torque produced during
        each step, N m.

        0 unless OPERATION ENABLED; saturated to +-max_torque_nm and slew-limited to
        torque_rate_limit_nm_per_s; with ``torque_time_constant_s`` > 0 the torque actual follows the
        slewed set-point with that first-order lag (exact for a set-point held over the step). The torque
        actual (what TPDO1 reports, from the motor current) has no ripple; the produced torque in step j is
        torque actual x (1 + a sin(n theta_j + phi)), the motor angle theta_j = ``motor_angle_rad`` +
        ``motor_speed_rad_s`` x j x dt_s extrapolated from the start.
        """
        cfg = self.config
        out: list[float] = []
        enabled = self.sm.operation_enabled
        goal = min(max(self.target_torque_nm, -cfg.max_torque_nm), cfg.max_torque_nm)
        step = cfg.torque_rate_limit_nm_per_s * dt_s
        tau = cfg.torque_time_constant_s
        k = 1.0 - math.exp(-dt_s / tau) if tau > 0 else 0.0
        a, n_rip, phase = cfg.torque_ripple_fraction, cfg.torque_ripple_per_rev, self.ripple_phase_rad
        for j in range(n_steps):
            if enabled:
                if tau > 0:
                    ref = self.torque_reference_nm
                    self.torque_reference_nm = ref + min(max(goal - ref, -step), step)
                    self.torque_actual_nm += (self.torque_reference_nm - self.torque_actual_nm) * k
                else:
                    self.torque_actual_nm += min(max(goal - self.torque_actual_nm, -step), step)
            else:
                self.torque_actual_nm = 0.0
                self.torque_reference_nm = 0.0
            if a > 0:
                theta = motor_angle_rad + motor_speed_rad_s * j * dt_s
                out.append(self.torque_actual_nm * (1.0 + a * math.sin(n_rip * theta + phase)))
            else:
                out.append(self.torque_actual_nm)
        return out

    def rotate(self, dt_s: float, mean_wheel_speed_rad_s: float) -> None:
        """The wheel turned at ``mean_wheel_speed_rad_s`` (mean over the step) for ``dt_s``: move the
        motor encoder (gear ratio x wheel angle)."""
        self.motor_angle_rad += self.config.gear_ratio * mean_wheel_speed_rad_s * dt_s

    def rotate_steps(self, dt_s: float, wheel_speeds_rad_s: np.ndarray) -> None:
        """:meth:`rotate` for each step between the wheel speeds ``wheel_speeds_rad_s`` at the step
        boundaries (n + 1 values, rad/s): the mean of each step's two ends (trapezoidal rule)."""
        g = self.config.gear_ratio
        w = wheel_speeds_rad_s.tolist()
        angle = self.motor_angle_rad
        for j in range(1, len(w)):
            angle += g * (0.5 * (w[j - 1] + w[j])) * dt_s
        self.motor_angle_rad = angle

    def sample(self, now_s: float) -> DriveTpdo:
        """The TPDO values at ``now_s``: encoder position (floor to increments) and the velocity an encoder
        gives, the count difference since the previous sample over the time between them (0 on the first)."""
        cpr = self.config.encoder_counts_per_rev
        counts = math.floor(self.motor_angle_rad / (2.0 * math.pi) * cpr)
        velocity = 0.0
        if self._prev_sample is not None:
            t_prev, c_prev = self._prev_sample
            if now_s > t_prev:
                velocity = (counts - c_prev) * 2.0 * math.pi / cpr / (now_s - t_prev)
        self._prev_sample = (now_s, counts)
        return DriveTpdo(
            statusword=self.sm.statusword(),
            torque_actual_nm=self.torque_actual_nm,
            velocity_actual_rad_s=velocity,
            position_actual_rad=counts * 2.0 * math.pi / cpr,
            position_counts=counts,
            gear_ratio=self.config.gear_ratio,
        )

    @property
    def heartbeat_state(self) -> NmtState:
        """NMT state byte for the heartbeat."""
        return self.nmt.state
