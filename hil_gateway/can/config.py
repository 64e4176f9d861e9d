"""CAN configuration: buses, node ids, bus assignment and every scaling constant (the ``[can]`` TOML table).

All values are validated at load time; a bad value raises :class:`ConfigError` naming the key and the
reason. See docs/can-interface.md for the meaning and the defaults.
"""

from __future__ import annotations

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
from hil_gateway.errors import ConfigError
from hil_gateway.resources import data_path
from hil_gateway.tomlconf import Checks, Table, read_toml

N_WHEELS = 4
N_LEGS = 4
N_CYLINDERS = 6
VELOCITY_UNITS = ("increments_per_second", "rpm")


class CanConfigError(ConfigError):
    """Invalid CAN configuration (names the file, the table and the key).

    ``hil_gateway.can.config.ConfigError`` stays importable: it is the base class, so ``except`` clauses
    written against it keep catching this.
    """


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


def _checks(table: str) -> Checks:
    return Checks(table, error=CanConfigError)


def validate(cfg: CanConfig) -> None:
    """Raise CanConfigError if anything is inconsistent (ranges, unknown buses, duplicate COB-IDs)."""
    _checks("can").check_number("control_period_s", cfg.control_period_s, gt=0.0)
    if not cfg.buses:
        raise CanConfigError("at least one bus is required", table="can.buses")
    for name, bus in cfg.buses.items():
        c = _checks(f"can.buses.{name}")
        if not isinstance(bus.interface, str) or not bus.interface:
            raise c.fail("interface", f"expected a python-can interface name, got {bus.interface!r}")
        if isinstance(bus.channel, bool) or not isinstance(bus.channel, str | int) or bus.channel == "":
            raise c.fail("channel", f"expected a channel name or number, got {bus.channel!r}")
        c.check_flag("fd", bus.fd)
        c.check_integer("bitrate", bus.bitrate, ge=10_000, le=8_000_000)
    for group in ("drives", "cylinders", "ins", "gateway"):
        name = getattr(cfg, group).bus
        if name not in cfg.buses:
            raise _checks(f"can.{group}").fail(
                "bus", f"unknown bus {name!r} (defined: {', '.join(cfg.buses)})"
            )
    d, c = cfg.drives, _checks("can.drives")
    if len(d.nodes) != N_WHEELS:
        raise c.fail("nodes", f"expected {N_WHEELS} node ids (W1..W4), got {len(d.nodes)}")
    for i, n in enumerate(d.nodes):
        c.check_integer(f"nodes[{i}]", n, ge=NODE_ID_MIN, le=NODE_ID_MAX)
    c.check_number("rated_torque_nm", d.rated_torque_nm, gt=0.0)
    c.check_number("gear_ratio", d.gear_ratio, gt=0.0)
    c.check_integer("encoder_increments_per_rev", d.encoder_increments_per_rev, ge=1, le=2**31 - 1)
    c.check_choice("velocity_unit", d.velocity_unit, VELOCITY_UNITS)
    c.check_number("heartbeat_period_s", d.heartbeat_period_s, gt=0.0)
    cy, c = cfg.cylinders, _checks("can.cylinders")
    if len(cy.nodes) != N_LEGS or any(len(leg) != N_CYLINDERS for leg in cy.nodes):
        raise c.fail("nodes", f"expected {N_LEGS} lists of {N_CYLINDERS} node ids")
    for li, leg in enumerate(cy.nodes):
        for ci, n in enumerate(leg):
            c.check_integer(f"nodes[{li}][{ci}]", n, ge=NODE_ID_MIN, le=NODE_ID_MAX)
    c.check_number("increments_per_m", cy.increments_per_m, gt=0.0)
    c.check_number("heartbeat_period_s", cy.heartbeat_period_s, gt=0.0)
    s, c = cfg.ins, _checks("can.ins")
    c.check_integer("source_address", s.source_address, ge=0, le=253)
    c.check_integer("inspvacmp_pgn", s.inspvacmp_pgn, ge=0, le=0x3FFFF)
    if (s.inspvacmp_pgn >> 8) & 0xFF < 240:
        raise c.fail("inspvacmp_pgn", f"{s.inspvacmp_pgn} is a PDU1 PGN; broadcast PDU2 (PF>=240) needed")
    if s.inspvacmp_pgn in (129025, 129026):
        raise c.fail("inspvacmp_pgn", f"{s.inspvacmp_pgn} collides with a standard PGN the INS sends")
    for key in ("inspvacmp_priority", "position_priority", "cog_sog_priority"):
        c.check_integer(key, getattr(s, key), ge=0, le=7)
    c.check_number("inspvacmp_rate_hz", s.inspvacmp_rate_hz, gt=0.0)
    c.check_number("rapid_rate_hz", s.rapid_rate_hz, gt=0.0)
    c.check_number("fast_packet_timeout_s", s.fast_packet_timeout_s, gt=0.0)
    g, c = cfg.gateway, _checks("can.gateway")
    c.check_integer("status_id", g.status_id, ge=1, le=0x7FF)
    c.check_integer("status_data_id", g.status_data_id, ge=0, le=0xFFFF)
    _check_unique_ids(cfg)


def _check_unique_ids(cfg: CanConfig) -> None:
    """Every 11-bit COB-ID on one wire must have exactly one owner."""
    owners: dict[tuple[tuple[str, str], int], str] = {}

    def claim(bus: str, cob: int, who: str) -> None:
        key = (cfg.buses[bus].physical_key, cob)
        if key in owners and owners[key] != who:
            raise CanConfigError(
                f"COB-ID 0x{cob:03X} on bus {bus!r} used by both {owners[key]} and {who}", table="can"
            )
        owners[key] = who

    nodes: dict[tuple[tuple[str, str], int], str] = {}
    devices = [(cfg.drives.bus, n, f"drive{i + 1}") for i, n in enumerate(cfg.drives.nodes)]
    for li, leg in enumerate(cfg.cylinders.nodes):
        devices += [(cfg.cylinders.bus, n, f"leg{li + 1}.cyl{ci + 1}") for ci, n in enumerate(leg)]
    for bus, node, who in devices:
        key = (cfg.buses[bus].physical_key, node)
        if key in nodes:
            raise CanConfigError(
                f"node id {node} on bus {bus!r} used by both {nodes[key]} and {who}", table="can"
            )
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


def config_from_dict(raw: dict[str, Any], file: str | Path | None = None) -> CanConfig:
    """Build and validate a CanConfig from the contents of the ``[can]`` table (missing keys: defaults).

    ``file``: where the table comes from, for the errors.
    """
    t = Table(raw, "can", file=file, error=CanConfigError)
    t.check_keys({"control_period_s", "buses", "drives", "cylinders", "ins", "gateway"})
    if t.get("buses") is None:
        buses = _default_buses()
    else:
        bt = t.table("buses")
        buses = {}
        for name in bt.raw:
            b = bt.table(name)
            b.table("kwargs")  # a table when given
            buses[name] = b.build(BusConfig)
    d = t.table("drives")
    drives = d.build(DrivesConfig, **({"nodes": tuple(d.array("nodes"))} if "nodes" in d else {}))
    c = t.table("cylinders")
    cyl_nodes = {}
    if "nodes" in c:
        legs = c.array("nodes")
        cyl_nodes["nodes"] = tuple(tuple(c.check_list(f"nodes[{i}]", leg)) for i, leg in enumerate(legs))
    kwargs: dict[str, Any] = {
        "buses": buses,
        "drives": drives,
        "cylinders": c.build(CylindersConfig, **cyl_nodes),
        "ins": t.table("ins").build(InsConfig),
        "gateway": t.table("gateway").build(GatewayConfig),
    }
    if "control_period_s" in t:
        kwargs["control_period_s"] = t.raw["control_period_s"]
    return t.make(CanConfig, kwargs)


def can_config_from_doc(doc: dict[str, Any], file: str | Path | None = None) -> CanConfig:
    """The ``[can]`` table of a parsed gateway.toml (required)."""
    if "can" not in doc:
        raise CanConfigError("no [can] table", file=file)
    return config_from_dict(doc["can"], file)


def default_config_path() -> Path:
    """The shipped gateway.toml."""
    return data_path("gateway.toml")


def load_can_config(path: str | Path | None = None) -> CanConfig:
    """Load the ``[can]`` table of a TOML file (default: the shipped gateway.toml) and validate it."""
    p = Path(path) if path is not None else default_config_path()
    return can_config_from_doc(read_toml(p, CanConfigError), p)
