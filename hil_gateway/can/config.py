"""CAN configuration: buses, node ids, bus assignment and every scaling constant (the ``[can]`` TOML table).

All values are validated at load time; a bad value raises :class:`ConfigError` naming the key and the
reason. See docs/can-interface.md for the meaning and the defaults.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil_gateway.can.cia402 import (
    COB_NMT,
    COB_SYNC,
    NODE_ID_MAX,
    NODE_ID_MIN,
    emcy_id,
    heartbeat_id,
    rpdo_id,
    tpdo_id,
)
from hil_gateway.resources import data_path

N_WHEELS = 4
N_LEGS = 4
N_CYLINDERS = 6
VELOCITY_UNITS = ("increments_per_second", "rpm")


class ConfigError(ValueError):
    """Invalid CAN configuration (the message names the key)."""


@dataclass(frozen=True)
class BusConfig:
    """One CAN bus as python-can opens it: ``can.Bus(interface=..., channel=..., bitrate=..., **kwargs)``."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    fd: bool = False
    kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def physical_key(self) -> tuple[str, str]:
        """Two bus names with the same key are the same wire (opened once)."""
        return (self.interface, str(self.channel))


@dataclass(frozen=True)
class DrivesConfig:
    """CiA 402 wheel drives in cyclic synchronous torque mode.

    Attributes:
        bus: bus name carrying the drives.
        nodes: CANopen node id of the drive of wheel W1..W4 (nodes[i-1] is wheel Wi).
        rated_torque_nm: motor rated torque (0x6076), N m; 1000 per mille of 0x6071/0x6077 equals it.
        gear_ratio: motor revolutions per wheel revolution (paper table 1: 40).
        encoder_increments_per_rev: motor encoder increments per motor revolution (0x6064 unit).
        velocity_unit: unit of 0x606C: "increments_per_second" or "rpm" (motor side).
        heartbeat_period_s: heartbeat producer time (0x1017), s.
    """

    bus: str = "drive"
    nodes: tuple[int, ...] = (1, 2, 3, 4)
    rated_torque_nm: float = 5.0
    gear_ratio: float = 40.0
    encoder_increments_per_rev: int = 65536
    velocity_unit: str = "increments_per_second"
    heartbeat_period_s: float = 0.1


def _default_cylinder_nodes() -> tuple[tuple[int, ...], ...]:
    return tuple(tuple(0x10 * leg + cyl for cyl in range(1, N_CYLINDERS + 1)) for leg in range(1, N_LEGS + 1))


@dataclass(frozen=True)
class CylindersConfig:
    """CiA 402 electric cylinders in cyclic synchronous position mode.

    Attributes:
        bus: bus name carrying the cylinders.
        nodes: nodes[leg-1][cyl-1] is the node id of cylinder cyl (1..6) of leg leg (1..4).
        increments_per_m: position increments (0x607A / 0x6064) per metre of elongation.
        heartbeat_period_s: heartbeat producer time, s.
    """

    bus: str = "leg"
    nodes: tuple[tuple[int, ...], ...] = field(default_factory=_default_cylinder_nodes)
    increments_per_m: float = 1_000_000.0
    heartbeat_period_s: float = 0.1


@dataclass(frozen=True)
class InsConfig:
    """SPAN GNSS/INS on NMEA 2000 (29-bit J1939 ids).

    Attributes:
        bus: bus name carrying the INS.
        source_address: J1939 source address of the receiver (0..253).
        inspvacmp_pgn: PGN of INSPVACMP as set by PGNCONFIG (default 130816).
        inspvacmp_priority: CAN priority of INSPVACMP (PGNCONFIG default 7).
        inspvacmp_rate_hz: INSPVACMP output rate (LOG CCOMx INSPVACMP ONTIME 0.02 -> 50 Hz).
        position_priority, cog_sog_priority: priorities of PGN 129025 / 129026 (NMEA 2000 default 2).
        rapid_rate_hz: output rate of PGN 129025 and 129026, Hz.
        fast_packet_timeout_s: a fast packet whose next piece comes later is dropped (NMEA 2000: 750 ms).
    """

    bus: str = "drive"
    source_address: int = 0x80
    inspvacmp_pgn: int = 130816
    inspvacmp_priority: int = 7
    inspvacmp_rate_hz: float = 50.0
    position_priority: int = 2
    cog_sog_priority: int = 2
    rapid_rate_hz: float = 10.0
    fast_packet_timeout_s: float = 0.75


@dataclass(frozen=True)
class GatewayConfig:
    """The gateway's own frames: status (E2E protected) and SYNC.

    Attributes:
        bus: bus name carrying the status frame.
        status_id: 11-bit COB-ID of GATEWAY_STATUS.
        status_data_id: 16-bit E2E Data ID included in the CRC.
    """

    bus: str = "drive"
    status_id: int = 0x120
    status_data_id: int = 0x0120


def _default_buses() -> dict[str, BusConfig]:
    return {"drive": BusConfig(channel="can0"), "leg": BusConfig(channel="can1")}


@dataclass(frozen=True)
class CanConfig:
    """The whole ``[can]`` table. ``control_period_s``: one SYNC per period on each bus (default 20 ms)."""

    control_period_s: float = 0.02
    buses: dict[str, BusConfig] = field(default_factory=_default_buses)
    drives: DrivesConfig = field(default_factory=DrivesConfig)
    cylinders: CylindersConfig = field(default_factory=CylindersConfig)
    ins: InsConfig = field(default_factory=InsConfig)
    gateway: GatewayConfig = field(default_factory=GatewayConfig)

    def __post_init__(self) -> None:
        validate(self)

    def physical_buses(self) -> dict[tuple[str, str], list[str]]:
        """Map physical key (interface, channel) -> bus names sharing that wire, in config order."""
        out: dict[tuple[str, str], list[str]] = {}
        for name, bus in self.buses.items():
            out.setdefault(bus.physical_key, []).append(name)
        return out

    def aliases(self, bus: str) -> list[str]:
        """All bus names on the same wire as ``bus`` (including itself)."""
        return self.physical_buses()[self.buses[bus].physical_key]

    def used_buses(self) -> list[str]:
        """Bus names referenced by a device group, in order drive, cylinders, ins, gateway (unique)."""
        names = [self.drives.bus, self.cylinders.bus, self.ins.bus, self.gateway.bus]
        return list(dict.fromkeys(names))

    def sync_buses(self) -> list[str]:
        """One bus name per distinct wire that carries drives or cylinders: the gateway sends SYNC there."""
        out: list[str] = []
        seen: set[tuple[str, str]] = set()
        for name in (self.drives.bus, self.cylinders.bus):
            key = self.buses[name].physical_key
            if key not in seen:
                seen.add(key)
                out.append(name)
        return out


def _check_int(value: Any, key: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"can.{key}: expected an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(f"can.{key}: {value} outside [{lo}, {hi}]")
    return value


def _check_pos(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < math.inf:
        raise ConfigError(f"can.{key}: expected a positive finite number, got {value!r}")
    return float(value)


def validate(cfg: CanConfig) -> None:
    """Raise ConfigError if anything is inconsistent (ranges, unknown buses, duplicate COB-IDs)."""
    _check_pos(cfg.control_period_s, "control_period_s")
    if not cfg.buses:
        raise ConfigError("can.buses: at least one bus is required")
    for name, bus in cfg.buses.items():
        if not isinstance(bus.interface, str) or not bus.interface:
            raise ConfigError(f"can.buses.{name}.interface: expected a python-can interface name")
        if isinstance(bus.channel, bool) or not isinstance(bus.channel, str | int) or bus.channel == "":
            raise ConfigError(
                f"can.buses.{name}.channel: expected a channel name or number, got {bus.channel!r}"
            )
        if not isinstance(bus.fd, bool):
            raise ConfigError(f"can.buses.{name}.fd: expected true or false, got {bus.fd!r}")
        _check_int(bus.bitrate, f"buses.{name}.bitrate", 10_000, 8_000_000)
    for group in ("drives", "cylinders", "ins", "gateway"):
        name = getattr(cfg, group).bus
        if name not in cfg.buses:
            raise ConfigError(f"can.{group}.bus: unknown bus {name!r} (defined: {', '.join(cfg.buses)})")
    d = cfg.drives
    if len(d.nodes) != N_WHEELS:
        raise ConfigError(f"can.drives.nodes: expected {N_WHEELS} node ids (W1..W4), got {len(d.nodes)}")
    for i, n in enumerate(d.nodes):
        _check_int(n, f"drives.nodes[{i}]", NODE_ID_MIN, NODE_ID_MAX)
    _check_pos(d.rated_torque_nm, "drives.rated_torque_nm")
    _check_pos(d.gear_ratio, "drives.gear_ratio")
    _check_int(d.encoder_increments_per_rev, "drives.encoder_increments_per_rev", 1, 2**31 - 1)
    if d.velocity_unit not in VELOCITY_UNITS:
        raise ConfigError(f"can.drives.velocity_unit: {d.velocity_unit!r} not one of {VELOCITY_UNITS}")
    _check_pos(d.heartbeat_period_s, "drives.heartbeat_period_s")
    c = cfg.cylinders
    if len(c.nodes) != N_LEGS or any(len(leg) != N_CYLINDERS for leg in c.nodes):
        raise ConfigError(f"can.cylinders.nodes: expected {N_LEGS} lists of {N_CYLINDERS} node ids")
    for li, leg in enumerate(c.nodes):
        for ci, n in enumerate(leg):
            _check_int(n, f"cylinders.nodes[{li}][{ci}]", NODE_ID_MIN, NODE_ID_MAX)
    _check_pos(c.increments_per_m, "cylinders.increments_per_m")
    _check_pos(c.heartbeat_period_s, "cylinders.heartbeat_period_s")
    s = cfg.ins
    _check_int(s.source_address, "ins.source_address", 0, 253)
    _check_int(s.inspvacmp_pgn, "ins.inspvacmp_pgn", 0, 0x3FFFF)
    if (s.inspvacmp_pgn >> 8) & 0xFF < 240:
        raise ConfigError(
            f"can.ins.inspvacmp_pgn: {s.inspvacmp_pgn} is a PDU1 PGN; broadcast PDU2 (PF>=240) needed"
        )
    if s.inspvacmp_pgn in (129025, 129026):
        raise ConfigError(
            f"can.ins.inspvacmp_pgn: {s.inspvacmp_pgn} collides with a standard PGN the INS sends"
        )
    for key in ("inspvacmp_priority", "position_priority", "cog_sog_priority"):
        _check_int(getattr(s, key), f"ins.{key}", 0, 7)
    _check_pos(s.inspvacmp_rate_hz, "ins.inspvacmp_rate_hz")
    _check_pos(s.rapid_rate_hz, "ins.rapid_rate_hz")
    _check_pos(s.fast_packet_timeout_s, "ins.fast_packet_timeout_s")
    g = cfg.gateway
    _check_int(g.status_id, "gateway.status_id", 1, 0x7FF)
    _check_int(g.status_data_id, "gateway.status_data_id", 0, 0xFFFF)
    _check_unique_ids(cfg)


def _check_unique_ids(cfg: CanConfig) -> None:
    """Every 11-bit COB-ID on one wire must have exactly one owner."""
    owners: dict[tuple[tuple[str, str], int], str] = {}

    def claim(bus: str, cob: int, who: str) -> None:
        key = (cfg.buses[bus].physical_key, cob)
        if key in owners and owners[key] != who:
            raise ConfigError(f"can: COB-ID 0x{cob:03X} on bus {bus!r} used by both {owners[key]} and {who}")
        owners[key] = who

    nodes: dict[tuple[tuple[str, str], int], str] = {}
    devices = [(cfg.drives.bus, n, f"drive{i + 1}") for i, n in enumerate(cfg.drives.nodes)]
    for li, leg in enumerate(cfg.cylinders.nodes):
        devices += [(cfg.cylinders.bus, n, f"leg{li + 1}.cyl{ci + 1}") for ci, n in enumerate(leg)]
    for bus, node, who in devices:
        key = (cfg.buses[bus].physical_key, node)
        if key in nodes:
            raise ConfigError(f"can: node id {node} on bus {bus!r} used by both {nodes[key]} and {who}")
        nodes[key] = who
    for bus in cfg.sync_buses():
        claim(bus, COB_NMT, "NMT")
        claim(bus, COB_SYNC, "SYNC")
    claim(cfg.gateway.bus, cfg.gateway.status_id, "GATEWAY_STATUS")
    for bus, node, who in devices:
        for cob, what in (
            (emcy_id(node), "EMCY"),
            (tpdo_id(node, 1), "TPDO1"),
            (rpdo_id(node, 1), "RPDO1"),
            (heartbeat_id(node), "HB"),
        ):
            claim(bus, cob, f"{who} {what}")
        if who.startswith("drive"):
            claim(bus, tpdo_id(node, 2), f"{who} TPDO2")


def _section(raw: dict[str, Any], key: str) -> dict[str, Any]:
    value = raw.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"can.{key}: expected a table")
    return value


def _build(cls: type, raw: dict[str, Any], key: str) -> Any:
    allowed = set(cls.__dataclass_fields__)
    unknown = set(raw) - allowed
    if unknown:
        raise ConfigError(f"can.{key}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    return cls(**raw)


def config_from_dict(raw: dict[str, Any]) -> CanConfig:
    """Build and validate a CanConfig from the contents of the ``[can]`` table (missing keys: defaults)."""
    if not isinstance(raw, dict):
        raise ConfigError("can: expected a table")
    top_allowed = {"control_period_s", "buses", "drives", "cylinders", "ins", "gateway"}
    unknown = set(raw) - top_allowed
    if unknown:
        raise ConfigError(f"can: unknown key(s) {sorted(unknown)}; allowed: {sorted(top_allowed)}")
    try:
        buses_raw = raw.get("buses")
        if buses_raw is None:
            buses = _default_buses()
        else:
            if not isinstance(buses_raw, dict):
                raise ConfigError("can.buses: expected a table of bus tables")
            buses = {}
            for name, b in buses_raw.items():
                if not isinstance(b, dict):
                    raise ConfigError(f"can.buses.{name}: expected a table")
                b = dict(b)
                extra = b.pop("kwargs", {})
                if not isinstance(extra, dict):
                    raise ConfigError(f"can.buses.{name}.kwargs: expected a table")
                buses[name] = _build(BusConfig, {**b, "kwargs": extra}, f"buses.{name}")
        drives_raw = dict(_section(raw, "drives"))
        if "nodes" in drives_raw:
            drives_raw["nodes"] = _as_tuple(drives_raw["nodes"], "drives.nodes")
        cyl_raw = dict(_section(raw, "cylinders"))
        if "nodes" in cyl_raw:
            legs = _as_tuple(cyl_raw["nodes"], "cylinders.nodes")
            cyl_raw["nodes"] = tuple(_as_tuple(leg, f"cylinders.nodes[{i}]") for i, leg in enumerate(legs))
        kwargs: dict[str, Any] = {
            "buses": buses,
            "drives": _build(DrivesConfig, drives_raw, "drives"),
            "cylinders": _build(CylindersConfig, cyl_raw, "cylinders"),
            "ins": _build(InsConfig, _section(raw, "ins"), "ins"),
            "gateway": _build(GatewayConfig, _section(raw, "gateway"), "gateway"),
        }
        if "control_period_s" in raw:
            kwargs["control_period_s"] = raw["control_period_s"]
        return CanConfig(**kwargs)
    except TypeError as exc:  # wrong shapes that slipped through
        raise ConfigError(f"can: {exc}") from exc


def _as_tuple(value: Any, key: str) -> tuple:
    if not isinstance(value, list | tuple):
        raise ConfigError(f"can.{key}: expected a list, got {value!r}")
    return tuple(value)


def default_config_path() -> Path:
    """The shipped gateway.toml."""
    return data_path("gateway.toml")


def load_can_config(path: str | Path | None = None) -> CanConfig:
    """Load the ``[can]`` table of a TOML file (default: the shipped gateway.toml) and validate it."""
    p = Path(path) if path is not None else default_config_path()
    try:
        with p.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"CAN config file not found: {p}") from exc
    except OSError as exc:  # a folder, no permission, ...
        raise ConfigError(f"{p}: cannot read: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from exc
    if "can" not in doc:
        raise ConfigError(f"{p}: no [can] table")
    try:
        return config_from_dict(doc["can"])
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc
