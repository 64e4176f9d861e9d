"""The ``[emulator]`` table: how the plant emulator runs (clock, start, physics step) and the settings of
its devices (drive slew rate, encoder, RPDO watchdogs, SPAN latency and noise) that replace the plant
profile's (docs/plant-emulator.md). Read by the emulator and by :func:`plant_emulator.devices.plant_models`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil_gateway.errors import ConfigError
from hil_gateway.tomlconf import Checks, Table, read_toml
from plant_emulator.clock import CLOCK_MODES
from plant_emulator.ins import InsErrors


class EmulatorConfigError(ConfigError):
    """Invalid ``[emulator]`` configuration (or ``[can]`` scaling that contradicts the robot)."""


@dataclass(frozen=True)
class EmulatorConfig:
    """The ``[emulator]`` table (all optional). SI units.

    Attributes:
        clock: "realtime" (wall clock) or "lockstep" (one control period per SYNC).
        start: "scenario" (the scenario's initial state, as ``hil-gateway sim``) or "rest" (standing still
            at the scenario's start pose, as a real robot on the bench).
        dt_s, substeps: physics step (<= 1 ms) and RK4 sub-steps per step.
        torque_rate_limit_nm_per_s: drive torque slew rate, N m/s.
        encoder_increments_per_rev: override of the drives' encoder resolution (default: [can.drives]).
        drive_rpdo_timeout_s, cylinder_rpdo_timeout_s: RPDO watchdog of enabled nodes, s.
        auto_start: nodes start NMT OPERATIONAL without an NMT start (default: wait for it, as CANopen).
        ins_latency_s, ins_position_noise_m, ins_velocity_noise_mps, ins_attitude_noise_rad, ins_seed:
            SPAN output latency and 1-sigma white noise; the seed makes noisy runs reproducible.
        origin_lat_deg, origin_lon_deg, origin_height_m: WGS84 origin of the world frame; default: the
            scenario's origin (the paper's test site in the shipped scenarios).
        status_period_s: how often ``run`` logs a one-line status, s of plant time (0: never).
        realtime_max_lag_s: realtime clock: the plant is never more than this behind the wall clock; wall
            time it could not simulate beyond that is skipped (counted, ``stats["lag_skipped_ms"]``) instead
            of being caught up at full speed (inf: catch up everything). Catching up seconds of lag in a
            burst (a plant starved while another process starts on the same CPU) runs plant time far faster
            than the RPDOs arrive, and every node's RPDO watchdog trips, s.
    """

    clock: str = "realtime"
    start: str = "scenario"
    dt_s: float = 0.001
    substeps: int = 8
    torque_rate_limit_nm_per_s: float = 1000.0
    encoder_increments_per_rev: int | None = None
    drive_rpdo_timeout_s: float = 0.1
    cylinder_rpdo_timeout_s: float = 0.1
    auto_start: bool = False
    ins_latency_s: float = 0.0
    ins_position_noise_m: float = 0.0
    ins_velocity_noise_mps: float = 0.0
    ins_attitude_noise_rad: float = 0.0
    ins_seed: int = 0
    origin_lat_deg: float | None = None
    origin_lon_deg: float | None = None
    origin_height_m: float | None = None
    status_period_s: float = 5.0
    realtime_max_lag_s: float = 0.05

    def __post_init__(self) -> None:
        c = Checks("emulator", error=EmulatorConfigError)
        c.check_number("realtime_max_lag_s", self.realtime_max_lag_s, gt=0.0, finite=False)
        c.check_choice("clock", self.clock, CLOCK_MODES)
        c.check_choice("start", self.start, ("scenario", "rest"))
        c.check_number("dt_s", self.dt_s, gt=0.0, le=0.001, note="s, >= 1 kHz")
        c.check_integer("substeps", self.substeps, ge=1)
        for name in ("torque_rate_limit_nm_per_s", "drive_rpdo_timeout_s", "cylinder_rpdo_timeout_s"):
            c.check_number(name, getattr(self, name), gt=0.0, finite=False)
        for name in (
            "ins_latency_s",
            "ins_position_noise_m",
            "ins_velocity_noise_mps",
            "ins_attitude_noise_rad",
        ):
            c.check_number(name, getattr(self, name), ge=0.0, finite=False)
        if (self.origin_lat_deg is None) != (self.origin_lon_deg is None):
            missing = "origin_lon_deg" if self.origin_lon_deg is None else "origin_lat_deg"
            raise c.fail(missing, "origin_lat_deg and origin_lon_deg go together")
        if self.origin_lat_deg is not None:
            c.check_number("origin_lat_deg", self.origin_lat_deg, ge=-90.0, le=90.0)
            c.check_number("origin_lon_deg", self.origin_lon_deg, ge=-180.0, le=180.0)
        if self.origin_height_m is not None:
            c.check_number("origin_height_m", self.origin_height_m, note="m")
        if self.encoder_increments_per_rev is not None:
            c.check_integer("encoder_increments_per_rev", self.encoder_increments_per_rev, ge=1)
        c.check_flag("auto_start", self.auto_start)
        c.check_integer("ins_seed", self.ins_seed, ge=0)
        c.check_number("status_period_s", self.status_period_s, ge=0.0, finite=False, note="0: never")

    @classmethod
    def from_dict(cls, raw: dict[str, Any], file: str | Path | None = None) -> EmulatorConfig:
        """Build from the ``[emulator]`` table; unknown keys are an error. ``file``: for the errors."""
        return Table(raw, "emulator", file=file, error=EmulatorConfigError).build(cls)

    def ins_errors(self, profile_errors: InsErrors) -> InsErrors:
        """The INS errors of a run: the profile's, with each non-zero ``ins_*`` figure in its place
        (``ins_attitude_noise_rad`` for roll / pitch and heading; the profile's correlation times)."""
        figures = {
            "latency_s": self.ins_latency_s,
            "position_rms_m": self.ins_position_noise_m,
            "velocity_rms_mps": self.ins_velocity_noise_mps,
            "roll_pitch_rms_rad": self.ins_attitude_noise_rad,
            "heading_rms_rad": self.ins_attitude_noise_rad,
        }
        return dataclasses.replace(profile_errors, **{k: v for k, v in figures.items() if v > 0})


def load_emulator_config(path: str | Path | None) -> EmulatorConfig:
    """The ``[emulator]`` table of a TOML file (defaults when the file or the table is absent)."""
    if path is None:
        return EmulatorConfig()
    doc = Table(read_toml(path, EmulatorConfigError), file=path, error=EmulatorConfigError)
    return EmulatorConfig.from_dict(doc.table("emulator").raw, path)
