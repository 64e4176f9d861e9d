"""Service configuration: the ``[service]`` and ``[zenoh]`` tables of gateway.toml (docs/service.md).

The control period is ``[can] control_period_s`` (one SYNC per period); it is not repeated here.
Every value is checked at load; a bad one raises ``ServiceConfigError`` naming the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from hil_gateway.perception.obstacles import PerceptionConfig
from hil_gateway.resources import data_path
from hil_gateway.service.supervisor import SupervisorConfig

CLOCKS = ("realtime", "lockstep")
PERCEPTION_REQUIRED = ("behaviour", "always", "never")


class ServiceConfigError(ValueError):
    """Invalid [service] / [zenoh] configuration (the message names the key)."""


@dataclass(frozen=True)
class StreamTimeouts:
    """Largest allowed age of each feedback stream before a safe stop, s.

    Attributes:
        drive_s: each drive's TPDO1 (statusword, torque) and TPDO2 (velocity, position), sent every SYNC.
        cylinder_s: each cylinder's TPDO1 (statusword, position), sent every SYNC.
        ins_s: INSPVACMP (50 Hz default).
    """

    drive_s: float = 0.1
    cylinder_s: float = 0.1
    ins_s: float = 0.1


@dataclass(frozen=True)
class ServiceConfig:
    """The gateway service's own settings.

    Attributes:
        scenario: scenario name or file (reference path, origin of the local frame, controller choice).
        clock: "realtime" (absolute deadlines on time.monotonic) or "lockstep" (wait for the plant's answer
            to each SYNC; for the emulator only).
        lockstep_wait_s: in lockstep, the longest wall time to wait for a cycle's feedback frames, s.
        timeouts: per-stream staleness limits.
        supervisor: start-up timeout and resume window.
        perception: acceptance and hold time of obstacle events.
        perception_required: "behaviour" (a safe stop when perception is lost while a behaviour other than
            plain tracking is active), "always", or "never".
        brake_gain_nm_per_radps: controlled stop: u_i = -gain * w_i while stopping (0: plain zero torque).
        brake_torque_max_nm: bound of the braking torque, N m at the motor shaft.
        shutdown_ramp_s: on SIGINT/SIGTERM, torque ramps linearly to zero over this time before disabling, s.
        status_period_s: zenoh status publication period, s.
        zenoh_config: zenoh config file ("" = the shipped hil_gateway/data/zenoh-peer.json5); relative paths
            are relative to the TOML file.
    """

    scenario: str = "test1"
    clock: str = "realtime"
    lockstep_wait_s: float = 0.5
    timeouts: StreamTimeouts = field(default_factory=StreamTimeouts)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    perception_required: str = "behaviour"
    brake_gain_nm_per_radps: float = 0.1
    brake_torque_max_nm: float = 1.5
    shutdown_ramp_s: float = 0.5
    status_period_s: float = 0.1
    zenoh_config: str = ""

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ServiceConfigError(f"service.clock must be one of {CLOCKS}, got {self.clock!r}")
        if self.perception_required not in PERCEPTION_REQUIRED:
            raise ServiceConfigError(
                f"service.perception_required must be one of {PERCEPTION_REQUIRED}, "
                f"got {self.perception_required!r}"
            )
        for name in ("lockstep_wait_s", "shutdown_ramp_s", "status_period_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ServiceConfigError(f"service.{name} must be a number > 0, got {v!r}")
        for name in ("brake_gain_nm_per_radps", "brake_torque_max_nm"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ServiceConfigError(f"service.{name} must be a number >= 0, got {v!r}")
        for f in fields(StreamTimeouts):
            v = getattr(self.timeouts, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ServiceConfigError(f"service.timeouts.{f.name} must be a number > 0, got {v!r}")

    def zenoh_config_path(self, base_dir: Path | None = None) -> Path:
        """The zenoh config file to open."""
        if not self.zenoh_config:
            return data_path("zenoh-peer.json5")
        p = Path(self.zenoh_config)
        return p if p.is_absolute() or base_dir is None else base_dir / p


def _sub(cls: type, raw: Any, key: str) -> Any:
    if raw is None:
        return cls()
    if not isinstance(raw, dict):
        raise ServiceConfigError(f"{key}: expected a table")
    allowed = {f.name for f in fields(cls)}
    unknown = set(raw) - allowed
    if unknown:
        raise ServiceConfigError(f"{key}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    try:
        return cls(**raw)
    except ServiceConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ServiceConfigError(f"{key}: {exc}") from exc


def service_config_from_dict(service: dict[str, Any] | None, zenoh: dict[str, Any] | None) -> ServiceConfig:
    """Build a ServiceConfig from the ``[service]`` and ``[zenoh]`` tables (missing keys: defaults)."""
    service = dict(service or {})
    zenoh = dict(zenoh or {})
    nested = {"timeouts": StreamTimeouts, "supervisor": SupervisorConfig, "perception": PerceptionConfig}
    kwargs: dict[str, Any] = {}
    for key, cls in nested.items():
        kwargs[key] = _sub(cls, service.pop(key, None), f"service.{key}")
    allowed = {f.name for f in fields(ServiceConfig)} - set(nested) - {"zenoh_config"}
    unknown = set(service) - allowed
    if unknown:
        raise ServiceConfigError(f"service: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    kwargs.update(service)
    z_unknown = set(zenoh) - {"config"}
    if z_unknown:
        raise ServiceConfigError(f"zenoh: unknown key(s) {sorted(z_unknown)}; allowed: ['config']")
    if "config" in zenoh:
        if not isinstance(zenoh["config"], str):
            raise ServiceConfigError("zenoh.config must be a path string")
        kwargs["zenoh_config"] = zenoh["config"]
    try:
        return ServiceConfig(**kwargs)
    except ServiceConfigError:
        raise
    except TypeError as exc:
        raise ServiceConfigError(f"service: {exc}") from exc


def load_service_config(path: str | Path | None = None) -> ServiceConfig:
    """Read ``[service]`` and ``[zenoh]`` of a TOML file (default: the shipped gateway.toml)."""
    p = Path(path) if path is not None else data_path("gateway.toml")
    try:
        with p.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ServiceConfigError(f"config file not found: {p}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ServiceConfigError(f"{p}: not valid TOML: {exc}") from None
    try:
        return service_config_from_dict(doc.get("service"), doc.get("zenoh"))
    except ServiceConfigError as exc:
        raise ServiceConfigError(f"{p}: {exc}") from None
