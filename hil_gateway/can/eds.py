"""CiA 306 electronic data sheets (``eds/*.eds``) and the object dictionary they describe.

- :data:`DRIVE_IDENTITY`, :data:`CYLINDER_IDENTITY`: identity (0x1018), default and supported modes of the
  two node kinds; :data:`DRIVE_PDOS`, :data:`CYLINDER_PDOS`: their PDO mappings, the layouts the DBC files
  give the PDO frames (``scripts/gen_eds.py`` writes the EDS files from these).
- :func:`read_eds`: an EDS file -> :class:`ObjectDictionary` (``$NODEID`` resolved for one node), read by
  the emulator's SDO server and by the gateway's commissioning step. Standard library only (configparser).
"""

from __future__ import annotations

import configparser
import re
from dataclasses import dataclass, field
from pathlib import Path

from hil_gateway.can.cia402 import ModeOfOperation, OdIndex, pdo_map_entry, supported_modes_bits
from hil_gateway.errors import HilError
from hil_gateway.resources import eds_dir as eds_dir  # re-exported: where the EDS files are

_M = ModeOfOperation
_I = OdIndex


class EdsError(HilError):
    """An EDS file that cannot be read or describes an object badly."""


@dataclass(frozen=True)
class DeviceIdentity:
    """What a node kind reports in 0x1018 (serial number: per device) and its modes of operation.

    The vendor id is a placeholder (not one assigned by CiA): a real drive's EDS brings its own.
    """

    vendor_name: str
    vendor_id: int
    product_name: str
    product_code: int
    revision: int
    default_mode: int
    supported_modes: int  # 0x6502 bits

    @classmethod
    def emulated(
        cls, product_name: str, product_code: int, default_mode: int, modes: tuple[int, ...]
    ) -> DeviceIdentity:
        """A node kind of the emulated robot: vendor "BITNAZA emulated", revision 1.0, supporting
        ``modes``."""
        return cls(
            vendor_name="BITNAZA emulated",
            vendor_id=0x00B17A2A,
            product_name=product_name,
            product_code=product_code,
            revision=0x00010000,
            default_mode=default_mode,
            supported_modes=supported_modes_bits(*modes),
        )


DRIVE_IDENTITY = DeviceIdentity.emulated(
    "BITNAZA wheel drive",
    0x57440001,
    _M.CYCLIC_SYNC_TORQUE,
    modes=(_M.CYCLIC_SYNC_POSITION, _M.CYCLIC_SYNC_VELOCITY, _M.CYCLIC_SYNC_TORQUE),
)
CYLINDER_IDENTITY = DeviceIdentity.emulated(
    "BITNAZA leg cylinder",
    0x4C430001,
    _M.CYCLIC_SYNC_POSITION,
    modes=(_M.PROFILE_POSITION, _M.CYCLIC_SYNC_POSITION),
)


@dataclass(frozen=True)
class PdoLayout:
    """One PDO: number 1..4 and its mapping entries (:func:`~hil_gateway.can.cia402.pdo_map_entry`)."""

    number: int
    entries: tuple[int, ...]


@dataclass(frozen=True)
class NodePdos:
    """The RPDOs and TPDOs of a node kind."""

    rpdos: tuple[PdoLayout, ...]
    tpdos: tuple[PdoLayout, ...]


# DBC DRIVEn_RPDO1 (controlword, target torque), DRIVEn_TPDO1 (statusword, torque actual), DRIVEn_TPDO2
# (velocity actual, position actual)
DRIVE_PDOS = NodePdos(
    rpdos=(PdoLayout(1, (pdo_map_entry(_I.CONTROLWORD, 0, 16), pdo_map_entry(_I.TARGET_TORQUE, 0, 16))),),
    tpdos=(
        PdoLayout(1, (pdo_map_entry(_I.STATUSWORD, 0, 16), pdo_map_entry(_I.TORQUE_ACTUAL, 0, 16))),
        PdoLayout(2, (pdo_map_entry(_I.VELOCITY_ACTUAL, 0, 32), pdo_map_entry(_I.POSITION_ACTUAL, 0, 32))),
    ),
)
# DBC LEGl_CYLc_RPDO1 (controlword, target position), LEGl_CYLc_TPDO1 (statusword, position actual)
CYLINDER_PDOS = NodePdos(
    rpdos=(PdoLayout(1, (pdo_map_entry(_I.CONTROLWORD, 0, 16), pdo_map_entry(_I.TARGET_POSITION, 0, 32))),),
    tpdos=(PdoLayout(1, (pdo_map_entry(_I.STATUSWORD, 0, 16), pdo_map_entry(_I.POSITION_ACTUAL, 0, 32))),),
)

DRIVE_EDS = "wheel_drive.eds"
CYLINDER_EDS = "cylinder.eds"


# --------------------------------------------------------------------------------------- data types


@dataclass(frozen=True)
class DataType:
    """A CiA 301 basic data type: size in bytes (0: variable, strings), signed, string."""

    name: str
    size: int
    signed: bool = False
    string: bool = False

    def encode(self, value: int | str | bytes) -> bytes:
        """Little-endian bytes of ``value`` (strings: ASCII / raw bytes)."""
        if self.string:
            return value.encode("latin-1") if isinstance(value, str) else bytes(value)  # type: ignore[union-attr]
        return int(value).to_bytes(self.size, "little", signed=self.signed)  # type: ignore[arg-type]

    def decode(self, data: bytes) -> int | str:
        """The value of ``data`` (exactly :attr:`size` bytes unless a string)."""
        if self.string:
            return data.decode("latin-1")
        return int.from_bytes(data[: self.size], "little", signed=self.signed)

    def bounds(self) -> tuple[int, int]:
        """Smallest and largest value of an integer type."""
        bits = 8 * self.size
        return (-(1 << bits - 1), (1 << bits - 1) - 1) if self.signed else (0, (1 << bits) - 1)


DATA_TYPES: dict[int, DataType] = {
    0x0001: DataType("BOOLEAN", 1),
    0x0002: DataType("INTEGER8", 1, signed=True),
    0x0003: DataType("INTEGER16", 2, signed=True),
    0x0004: DataType("INTEGER32", 4, signed=True),
    0x0005: DataType("UNSIGNED8", 1),
    0x0006: DataType("UNSIGNED16", 2),
    0x0007: DataType("UNSIGNED32", 4),
    0x0009: DataType("VISIBLE_STRING", 0, string=True),
    0x000A: DataType("OCTET_STRING", 0, string=True),
}


# --------------------------------------------------------------------------------- object dictionary


@dataclass
class OdEntry:
    """One variable of the object dictionary (a VAR, or one sub-index of a RECORD / ARRAY)."""

    index: int
    subindex: int
    name: str
    data_type: DataType
    access: str  # ro, wo, rw, rwr, rww, const
    value: int | str
    default: int | str
    pdo_mappable: bool = False
    low: int | None = None
    high: int | None = None

    @property
    def readable(self) -> bool:
        return "r" in self.access or self.access == "const"

    @property
    def writable(self) -> bool:
        return "w" in self.access

    def in_range(self, value: int) -> bool:
        """True when ``value`` fits the data type and the EDS LowLimit / HighLimit."""
        lo, hi = self.data_type.bounds()
        lo = lo if self.low is None else self.low
        hi = hi if self.high is None else self.high
        return lo <= value <= hi


@dataclass
class ObjectDictionary:
    """The variables of one node by (index, sub-index); ``names`` the object names by index."""

    node_id: int
    entries: dict[tuple[int, int], OdEntry] = field(default_factory=dict)
    names: dict[int, str] = field(default_factory=dict)

    def __contains__(self, key: tuple[int, int]) -> bool:
        return key in self.entries

    def get(self, index: int, subindex: int = 0) -> OdEntry | None:
        return self.entries.get((index, subindex))

    def has_index(self, index: int) -> bool:
        return index in self.names

    def value(self, index: int, subindex: int = 0) -> int | str:
        """Current value (KeyError if absent)."""
        return self.entries[(index, subindex)].value

    def set(self, index: int, subindex: int, value: int | str) -> None:
        """Set a value directly (the device's own update, no access check)."""
        self.entries[(index, subindex)].value = value

    def reset(self) -> None:
        """All values back to their defaults (NMT reset node)."""
        for e in self.entries.values():
            e.value = e.default


_NODEID = re.compile(r"\$NODEID", re.IGNORECASE)


def _number(text: str, node_id: int, what: str) -> int:
    s = text.strip()
    try:
        if "$" in s:
            return sum(
                int(part.strip(), 0) for part in _NODEID.sub(str(node_id), s).split("+") if part.strip()
            )
        return int(s, 0)
    except ValueError:
        raise EdsError(f"{what}: {text!r} is not a number") from None


def _entry(sec: configparser.SectionProxy, index: int, sub: int, node_id: int, where: str) -> OdEntry:
    try:
        dt_code = int(sec["DataType"], 0)
    except (KeyError, ValueError):
        raise EdsError(f"{where}: DataType missing or not a number") from None
    dt = DATA_TYPES.get(dt_code)
    if dt is None:
        raise EdsError(f"{where}: data type 0x{dt_code:04X} not supported")
    raw = sec.get("DefaultValue", "")
    default: int | str = raw if dt.string else (_number(raw, node_id, where) if raw.strip() else 0)
    low = sec.get("LowLimit", "").strip()
    high = sec.get("HighLimit", "").strip()
    return OdEntry(
        index=index,
        subindex=sub,
        name=sec.get("ParameterName", f"0x{index:04X}sub{sub}"),
        data_type=dt,
        access=sec.get("AccessType", "rw").strip().lower(),
        value=default,
        default=default,
        pdo_mappable=sec.get("PDOMapping", "0").strip() not in ("", "0"),
        low=_number(low, node_id, where) if low and not dt.string else None,
        high=_number(high, node_id, where) if high and not dt.string else None,
    )


def read_eds(path: str | Path, node_id: int) -> ObjectDictionary:
    """The object dictionary of node ``node_id`` described by the EDS file ``path`` (EdsError if bad)."""
    cp = configparser.ConfigParser(interpolation=None, strict=False)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    try:
        with open(path, encoding="latin-1") as f:
            cp.read_file(f)
    except (OSError, configparser.Error) as exc:
        raise EdsError(f"{path}: cannot read the EDS: {exc}") from None
    od = ObjectDictionary(node_id)
    top = re.compile(r"^[0-9A-Fa-f]{4}$")
    for name in cp.sections():
        if not top.match(name):
            continue
        index = int(name, 16)
        sec = cp[name]
        od.names[index] = sec.get("ParameterName", name)
        where = f"{path} [{name}]"
        try:
            object_type = int(sec.get("ObjectType", "0x7"), 0)
        except ValueError:
            raise EdsError(f"{where}: ObjectType not a number") from None
        if object_type == 0x7:
            od.entries[(index, 0)] = _entry(sec, index, 0, node_id, where)
            continue
        for sub_name in cp.sections():
            m = re.fullmatch(rf"{name}sub([0-9A-Fa-f]+)", sub_name, re.IGNORECASE)
            if m:
                sub = int(m.group(1), 16)
                od.entries[(index, sub)] = _entry(cp[sub_name], index, sub, node_id, f"{path} [{sub_name}]")
    if (0x1018, 1) not in od.entries:
        raise EdsError(f"{path}: no identity object 0x1018")
    return od
