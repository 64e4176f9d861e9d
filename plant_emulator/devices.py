"""The robot's devices around ``PlantPhysics`` without a bus: one implementation of the plant's actuator
and sensor models (a plant profile applied), used by the :class:`~plant_emulator.emulator.Emulator`
(which puts them on CAN) and by ``hil-gateway sim`` (``PlantDevices``, no bus).

- :func:`plant_models`: the plant's parameters, physics options, drive and INS configuration from the
  controller's robot parameters, a :class:`~plant_emulator.profile.PlantProfile` and the run's seed.
- :func:`advance_with_drives`: integrate physics steps with the drives' torque loops producing each step's
  torque and their encoders following the wheels (the emulator's inner loop).
- :class:`PlantDevices`: physics + 4 wheel drives (CiA 402 torque mode, enabled) + cylinders + SPAN INS,
  stepped per control period by the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil_gateway.can.config import CanConfig
from hil_gateway.model.params import RobotParams
from hil_gateway.world.geodesy import EnuOrigin
from plant_emulator.cia402 import NmtState
from plant_emulator.config import EmulatorConfig
from plant_emulator.drive import DriveConfig, DriveTpdo, WheelDrive
from plant_emulator.ins import InsConfig, InsModel, InsSolution
from plant_emulator.physics import PhysicsOptions, PlantPhysics
from plant_emulator.profile import PlantProfile

CHUNK_S = 0.005  # integration chunk: drive / INS per 1 ms step, one physics call per chunk, s

# independent random streams of one run, all derived from its seed: the INS model draws from
# default_rng(seed) (InsConfig.seed), the drives' ripple phases from default_rng([seed, RNG_STREAM_DRIVES])
RNG_STREAM_DRIVES = 1

# CiA 402 controlwords: shutdown, enable operation
_CW_SHUTDOWN = 0x06
_CW_ENABLE_OPERATION = 0x0F


@dataclass(frozen=True)
class PlantModels:
    """Everything the plant's devices are built from (see :func:`plant_models`).

    Attributes:
        params: the plant's robot parameters (the profile's mismatch applied to the controller's).
        dt_s: physics step, s.
        physics_options: integration options (cylinder position loop included).
        drive: configuration of the four wheel drives.
        ins: configuration of the SPAN INS model (errors, latency, seed).
        ripple_phases_rad: torque ripple phase of drives W1..W4, rad (from the seed).
        profile: the profile applied.
        seed: the run's seed.
    """

    params: RobotParams
    dt_s: float
    physics_options: PhysicsOptions
    drive: DriveConfig
    ins: InsConfig
    ripple_phases_rad: tuple[float, ...]
    profile: PlantProfile
    seed: int

    def summary(self) -> dict[str, Any]:
        """The ``plant`` object of metrics.json (effective INS figures)."""
        return self.profile.summary(self.seed, self.ins.errors)


def plant_models(
    params: RobotParams,
    profile: PlantProfile,
    seed: int,
    can_cfg: CanConfig,
    origin: EnuOrigin,
    config: EmulatorConfig | None = None,
) -> PlantModels:
    """The plant's models for ``profile`` and ``seed``; ``config``: the ``[emulator]`` settings (default:
    ``EmulatorConfig()``): physics step, drive slew rate and RPDO watchdog, and figures that replace the
    profile's.

    ``[emulator] encoder_increments_per_rev`` (when set) wins over the profile's encoder, which wins over
    the bus scaling ``[can.drives] encoder_increments_per_rev``; non-zero ``[emulator] ins_*`` figures
    replace the profile's INS errors (:meth:`EmulatorConfig.ins_errors`).
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    c = config or EmulatorConfig()
    d = can_cfg.drives
    pd = profile.drive
    drive = DriveConfig(
        max_torque_nm=params.motor_torque_max_nm,
        torque_rate_limit_nm_per_s=c.torque_rate_limit_nm_per_s,
        encoder_counts_per_rev=c.encoder_increments_per_rev
        or pd.encoder_counts_per_rev
        or d.encoder_increments_per_rev,
        gear_ratio=d.gear_ratio,
        rpdo_timeout_s=c.drive_rpdo_timeout_s,
        torque_time_constant_s=pd.torque_time_constant_s,
        torque_ripple_fraction=pd.torque_ripple_fraction,
        torque_ripple_per_rev=pd.torque_ripple_per_rev,
    )
    ins = InsConfig(
        origin=origin,
        inspvacmp_rate_hz=can_cfg.ins.inspvacmp_rate_hz,
        position_rapid_rate_hz=can_cfg.ins.rapid_rate_hz,
        cog_sog_rate_hz=can_cfg.ins.rapid_rate_hz,
        errors=c.ins_errors(profile.ins),
        seed=seed,
    )
    rng = np.random.default_rng([seed, RNG_STREAM_DRIVES])
    phases = tuple(float(v) for v in rng.uniform(0.0, 2.0 * math.pi, 4))
    return PlantModels(
        params=profile.plant_params(params),
        dt_s=c.dt_s,
        physics_options=PhysicsOptions(
            substeps=c.substeps, cylinder_time_constant_s=profile.cylinder.time_constant_s
        ),
        drive=drive,
        ins=ins,
        ripple_phases_rad=phases,
        profile=profile,
        seed=seed,
    )


def advance_with_drives(physics: PlantPhysics, drives: list[WheelDrive], n_steps: int) -> np.ndarray:
    """``n_steps`` physics steps; each drive's :meth:`~WheelDrive.update_steps` produces its torque per step
    (its ripple at the motor angle extrapolated with the wheel speed at the start), then the encoders
    follow the wheels (trapezoidal rule). Returns the states at the step boundaries, (n_steps + 1, 10)."""
    dt = physics.dt_s
    w0 = physics.state[6:10]
    per_drive = [
        d.update_steps(dt, n_steps, d.motor_angle_rad, d.config.gear_ratio * float(w0[i]))
        for i, d in enumerate(drives)
    ]
    xs = physics.advance_steps(list(zip(*per_drive, strict=True)))
    for i, d in enumerate(drives):
        d.rotate_steps(dt, xs[:, 6 + i])
    return xs


class PlantDevices:
    """The plant as a controller sees it, without a bus (``hil-gateway sim`` with ``[sim] io = "emulated"``).

    Per control period the caller: reads :meth:`wheel_feedback` and :attr:`cylinder_positions_m` and the
    INS solutions :meth:`advance` delivered, commands with :meth:`command` (the torque takes effect at
    once, as an RPDO at the SYNC), then :meth:`advance` over the period.
    """

    def __init__(self, models: PlantModels, scenario: Any, initial_state: Any = None) -> None:
        self.models = models
        self.physics = PlantPhysics(
            models.params, scenario, models.dt_s, models.physics_options, initial_state
        )
        self.drives = [
            WheelDrive(node_id=i + 1, config=models.drive, ripple_phase_rad=models.ripple_phases_rad[i])
            for i in range(4)
        ]
        for d in self.drives:  # NMT operational, CiA 402 to OPERATION ENABLED
            d.nmt.state = NmtState.OPERATIONAL
            for cw in (_CW_SHUTDOWN, _CW_ENABLE_OPERATION):
                d.receive_rpdo(cw, 0.0, 0.0)
                d.sync()
        self.ins = InsModel(models.ins)

    @property
    def t_s(self) -> float:
        """Plant time, s."""
        return self.physics.t_s

    @property
    def cylinder_positions_m(self) -> np.ndarray:
        """(4, 6) cylinder elongations, m (exact; the position sensor's resolution is the bus's)."""
        return self.physics.cylinder_positions_m.copy()

    def command(self, torque_nm: Any, cylinder_targets_m: Any | None) -> None:
        """Torque set-points of W1..W4 (N m, motor shaft) and (4, 6) cylinder targets (m; None: hold)."""
        for d, u in zip(self.drives, np.asarray(torque_nm, float).reshape(4), strict=True):
            d.receive_rpdo(_CW_ENABLE_OPERATION, float(u), self.t_s)
            d.sync()
        if cylinder_targets_m is not None:
            self.physics.set_cylinder_targets(cylinder_targets_m)

    def advance(self, duration_s: float) -> list[tuple[float, str, InsSolution]]:
        """Integrate ``duration_s`` (whole physics steps); returns the INS outputs delivered meanwhile as
        (delivery time s, output name, solution), oldest first."""
        ph = self.physics
        dt = ph.dt_s
        n = round(duration_s / dt)
        chunk = max(1, round(CHUNK_S / dt))
        out: list[tuple[float, str, InsSolution]] = []
        done = 0
        while done < n:
            k = ph.steps
            m = min(n - done, chunk - k % chunk)
            xs = advance_with_drives(ph, self.drives, m)
            for j in range(1, m + 1):
                t = (k + j) * dt
                out += [
                    (t, name, sol) for name, sol in self.ins.measure(t, xs[j], ph.grade_rad, ph.elevation_m)
                ]
            done += m
        return out

    def wheel_feedback(self, now_s: float) -> list[DriveTpdo]:
        """The drives' TPDO values at ``now_s`` (encoder position and velocity, as at a SYNC)."""
        return [d.sample(now_s) for d in self.drives]
