"""Service configuration: the ``[service]`` and ``[zenoh]`` tables of gateway.toml (docs/service.md).

The control period is ``[can] control_period_s`` (one SYNC per period); it is not repeated here.
Every value is checked at load; a bad one raises ``ServiceConfigError`` naming the file, table and key.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from hil_gateway.errors import ConfigError
from hil_gateway.perception.obstacles import PerceptionConfig
from hil_gateway.perception.ros2_topics import Ros2Config
from hil_gateway.resources import data_path
from hil_gateway.service.can_monitor import CanMonitorConfig
from hil_gateway.service.commissioning import CommissioningConfig
from hil_gateway.service.supervisor import SupervisorConfig
from hil_gateway.tomlconf import Checks, Table, read_toml

CLOCKS = ("realtime", "lockstep")
PERCEPTION_REQUIRED = ("behaviour", "always", "never")
ESTIMATORS = ("kalman", "raw")


class ServiceConfigError(ConfigError):
    """Invalid [service] / [zenoh] configuration."""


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
        feedback_coalesce_s: realtime: when a cycle's feedback has begun to arrive and more is expected,
            wait this long before the next read instead of waking for each frame, s (0: wake per frame).
            The rest of the burst queues meanwhile and is read in one go: fewer wake-ups and context
            switches per period (on a bus at 1 Mbit/s the 74 frames of a period take about 8 ms to
            arrive), for at most this much added feedback-to-command latency.
        timeouts: per-stream staleness limits.
        supervisor: start-up timeout and resume window.
        perception: acceptance and hold time of obstacle events.
        can_monitor: reactions to duplicate producers, foreign NMT / master frames, EMCY frames
            (``[service.can_monitor]``, service.can_monitor).
        commissioning: SDO commissioning of the nodes at start-up (``[service.commissioning]``,
            service.commissioning: identity, PDO mapping, heartbeat time, mode of operation).
        perception_required: "behaviour" (a safe stop when perception is lost while a behaviour other than
            plain tracking is active), "always", or "never".
        brake_gain_nm_per_radps: controlled stop: u_i = -gain * w_i while stopping (0: plain zero torque).
        brake_torque_max_nm: bound of the braking torque, N m at the motor shaft.
        shutdown_brake_max_s: on SIGINT/SIGTERM the drives brake in closed loop (brake_gain) until the robot
            is at rest (< 0.05 m/s), at most this long, then they are disabled, s.
        status_period_s: zenoh status publication period, s.
        zenoh_config: zenoh config file ("" = the shipped hil_gateway/data/zenoh-peer.json5); relative paths
            are relative to the TOML file.
        estimator: "kalman" (hil_gateway.estimation.kalman: fuses INS at its measurement time, wheel speeds
            and torques, gates outliers, predicts to the control instant) or "raw" (the INS solution as
            the state, dead-reckoned from its arrival; the first pipeline's estimator, for comparison).
        ins_latency_s: the INS's fixed delivery latency (its datasheet figure: SPAN-CPT 20 ms), s. The
            measurement time of a solution is its GNSS time mapped to the service clock, minus this.
        ins_position_std_m: the INS position accuracy the Kalman filter assumes (1 sigma), m (SPAN-CPT RTK:
            0.01 m; 0 = the filter's default).
        sigusr1_resume: SIGUSR1 counts as a resume command (off by default: a signal carries no identity;
            on the robot resume through the authenticated zenoh command key).
        robot: this configuration drives the real robot: ``hil-gateway check`` then refuses a zenoh
            command path without TLS and access control (perception.zenoh_policy). Also assumed, whatever
            this says, with clock "realtime" and a socketcan bus on a channel that is not a vcan.
        zenoh_router_config: the zenoh router's configuration file (``[zenoh] router_config``), read by
            ``hil-gateway check`` for its access control ("" = none given); relative to the TOML file.
        ros2: the ROS 2 topics on zenoh (``[zenoh] ros2``, ``ros2_prefix``, ``ros2_frame_id``;
            perception.ros2_topics): odometry, obstacle markers and diagnostics as CDR for
            zenoh-bridge-ros2dds.
    """

    scenario: str = "test1"
    clock: str = "realtime"
    lockstep_wait_s: float = 0.5
    feedback_coalesce_s: float = 0.001
    timeouts: StreamTimeouts = field(default_factory=StreamTimeouts)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    can_monitor: CanMonitorConfig = field(default_factory=CanMonitorConfig)
    commissioning: CommissioningConfig = field(default_factory=CommissioningConfig)
    perception_required: str = "behaviour"
    brake_gain_nm_per_radps: float = 0.1
    brake_torque_max_nm: float = 1.5
    shutdown_brake_max_s: float = 5.0
    status_period_s: float = 0.1
    zenoh_config: str = ""
    estimator: str = "kalman"
    ins_latency_s: float = 0.02
    ins_position_std_m: float = 0.0
    sigusr1_resume: bool = False
    robot: bool = False
    zenoh_router_config: str = ""
    ros2: Ros2Config = field(default_factory=Ros2Config)

    def __post_init__(self) -> None:
        c = Checks("service", error=ServiceConfigError)
        c.check_choice("clock", self.clock, CLOCKS)
        c.check_choice("estimator", self.estimator, ESTIMATORS)
        c.check_number("ins_latency_s", self.ins_latency_s, ge=0.0, le=1.0)
        c.check_number("ins_position_std_m", self.ins_position_std_m, ge=0.0, le=10.0)
        c.check_choice("perception_required", self.perception_required, PERCEPTION_REQUIRED)
        for name in ("lockstep_wait_s", "shutdown_brake_max_s", "status_period_s"):
            c.check_number(name, getattr(self, name), gt=0.0)
        c.check_number("feedback_coalesce_s", self.feedback_coalesce_s, ge=0.0, le=0.01)
        for name in ("brake_gain_nm_per_radps", "brake_torque_max_nm"):
            c.check_number(name, getattr(self, name), ge=0.0)
        c = Checks("service.timeouts", error=ServiceConfigError)
        for f in fields(StreamTimeouts):
            c.check_number(f.name, getattr(self.timeouts, f.name), gt=0.0)

    def zenoh_config_path(self, base_dir: Path | None = None) -> Path:
        """The zenoh config file to open."""
        if not self.zenoh_config:
            return data_path("zenoh-peer.json5")
        p = Path(self.zenoh_config)
        return p if p.is_absolute() or base_dir is None else base_dir / p

    def zenoh_router_config_path(self, base_dir: Path | None = None) -> Path | None:
        """The zenoh router's config file (None: not given)."""
        if not self.zenoh_router_config:
            return None
        p = Path(self.zenoh_router_config)
        return p if p.is_absolute() or base_dir is None else base_dir / p


NESTED = {
    "timeouts": StreamTimeouts,
    "supervisor": SupervisorConfig,
    "perception": PerceptionConfig,
    "can_monitor": CanMonitorConfig,
    "commissioning": CommissioningConfig,
}


#: [zenoh] key -> Ros2Config field
ROS2_KEYS = {"ros2": "enabled", "ros2_prefix": "prefix", "ros2_frame_id": "frame_id"}


def service_config_from_dict(
    service: dict[str, Any] | None, zenoh: dict[str, Any] | None, file: str | Path | None = None
) -> ServiceConfig:
    """Build a ServiceConfig from the ``[service]`` and ``[zenoh]`` tables (missing keys: defaults).

    ``file``: where the tables come from, for the errors.
    """
    t = Table(service or {}, "service", file=file, error=ServiceConfigError)
    z = Table(zenoh or {}, "zenoh", file=file, error=ServiceConfigError)
    t.check_keys({f.name for f in fields(ServiceConfig)} - {"zenoh_config", "zenoh_router_config", "ros2"})
    kwargs: dict[str, Any] = {k: v for k, v in t.raw.items() if k not in NESTED}
    for key, cls in NESTED.items():
        kwargs[key] = t.table(key).build(cls)
    z.check_keys({"config", "router_config", *ROS2_KEYS})
    if "config" in z:
        kwargs["zenoh_config"] = z.text("config")
    if "router_config" in z:
        kwargs["zenoh_router_config"] = z.text("router_config")
    ros2 = {field_: z.raw[key] for key, field_ in ROS2_KEYS.items() if key in z}
    kwargs["ros2"] = z.make(Ros2Config, ros2)
    return t.make(ServiceConfig, kwargs)


def load_service_config(path: str | Path | None = None) -> ServiceConfig:
    """Read ``[service]`` and ``[zenoh]`` of a TOML file (default: the shipped gateway.toml)."""
    p = Path(path) if path is not None else data_path("gateway.toml")
    doc = read_toml(p, ServiceConfigError)
    return service_config_from_dict(doc.get("service"), doc.get("zenoh"), p)
