"""The bus mapping a trace carries: trace channel -> configured bus name(s) -> DBC file(s) (docs/traces.md).

Every trace the project writes keeps it: in a sidecar ``TRACE.buses.json`` next to the file (every format),
and also inside the file where the format has room for it without disturbing other readers (``.asc``:
a ``//`` comment line, ``.trc``: a ``;`` comment line, ``.db``: a table of its own). ``decode`` and
``replay-check`` read it, so the user never has to repeat which channel was which bus.

How each format keeps the channel (``FORMAT_CHANNELS``), as :func:`hil_gateway.traces.tracefile.read_trace`
returns it: ``.log`` the name (``vcan0``, ``drive``); ``.blf``, ``.asc``, ``.mf4`` and ``.trc`` a number (the
recorder numbers the wires 0, 1, ...; ``read_trace`` makes the 1-based ``.trc`` numbers 0-based); ``.csv`` and
``.db`` none (the recorder refuses a second wire for them).
"""

from __future__ import annotations

import json
import pathlib
import sqlite3
from dataclasses import dataclass, field, replace
from typing import Any

from hil_gateway.can.cia402 import COB_NMT, COB_SYNC, rpdo_id
from hil_gateway.can.config import BusConfig, CanConfig
from hil_gateway.errors import HilError

BUSMAP_FORMAT = "hil-gateway bus map"
BUSMAP_VERSION = 1
SIDECAR_SUFFIX = ".buses.json"
EMBED_TAG = "hil-gateway-buses"
DB_TABLE = "hil_gateway_bus_map"

# How a format keeps the channel of a frame: "name" (text as recorded), "number" (an integer per wire),
# None (not at all). ".txt" is write-only (python-can has no reader for its printout).
FORMAT_CHANNELS: dict[str, str | None] = {
    ".log": "name",
    ".txt": "name",
    ".blf": "number",
    ".asc": "number",
    ".trc": "number",
    ".mf4": "number",
    ".csv": None,
    ".db": None,
}
# Formats whose reader gives times relative to the first frame (the map keeps the absolute start)
RELATIVE_TIME_FORMATS = frozenset({".asc"})
# Formats that keep the direction flag (is_rx: R/T); .csv and .db lose it
DIRECTION_FORMATS = frozenset({".log", ".blf", ".asc", ".trc", ".mf4"})

# DBC file of each device group's bus (scripts/gen_dbc.py writes them)
DBC_DRIVE = ("drive_bus.dbc", "drive_bus_reassembled.dbc")
DBC_LEG = ("leg_bus.dbc",)


class BusMapError(HilError, ValueError):
    """A bus map that cannot be read or does not fit the configuration (the message says why)."""


@dataclass(frozen=True)
class Wire:
    """One physical bus of a trace.

    Attributes:
        channel: the channel of its frames as ``read_trace`` returns it (``"vcan0"``, ``"drive"``, 0, 1),
            or None when the format keeps no channel.
        buses: the configured bus names on this wire (several when they share it, e.g. drive and leg on
            one vcan0); empty for a wire the recording could not name.
        dbc: the DBC files that describe its frames.
        interface: python-can interface it was recorded on (``socketcan``, ``virtual``), if known.
        device_channel: the channel it was opened on (``vcan0``, ``can1``), if known.
    """

    channel: str | int | None
    buses: tuple[str, ...]
    dbc: tuple[str, ...] = ()
    interface: str | None = None
    device_channel: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "channel": self.channel,
            "buses": list(self.buses),
            "dbc": list(self.dbc),
            "interface": self.interface,
            "device_channel": self.device_channel,
        }


@dataclass(frozen=True)
class BusMap:
    """What a trace's channels mean, plus what the recording knows about itself.

    Attributes:
        wires: one entry per physical bus.
        trace_format: the file extension (``.log``, ``.blf``, ...).
        direction: meaning of the R/T flag: ``"gateway"`` (T = a frame the gateway sends: NMT, SYNC, its
            status frame, the RPDOs; R = every other frame).
        time_origin_s: absolute time of the first frame (Unix s), for formats that store relative times.
        frames: frames written into the file; dropped: frames the kernel dropped before the recorder read
            them (SO_RXQ_OVFL; None: not known on that interface).
    """

    wires: tuple[Wire, ...]
    trace_format: str = ""
    direction: str = "gateway"
    time_origin_s: float | None = None
    frames: int | None = None
    dropped: int | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": BUSMAP_FORMAT,
            "version": BUSMAP_VERSION,
            "trace_format": self.trace_format,
            "direction": self.direction,
            "time_origin_s": self.time_origin_s,
            "frames": self.frames,
            "dropped": self.dropped,
            "wires": [w.to_json() for w in self.wires],
            "notes": list(self.notes),
        }

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=1)

    def bus_of_channel(self) -> dict[str | int | None, str]:
        """Trace channel -> the first bus name of its wire (the codec decodes every alias of a wire)."""
        return {w.channel: w.buses[0] for w in self.wires if w.buses}


def _channel(value: Any, where: str) -> str | int | None:
    if value is None or (isinstance(value, int | str) and not isinstance(value, bool)):
        return value
    raise BusMapError(f"{where}: 'channel' must be a string, an integer or null, got {value!r}")


def bus_map_from_json(obj: Any, where: str = "bus map") -> BusMap:
    """Parse the JSON form (BusMapError naming the member when it is malformed)."""
    if not isinstance(obj, dict) or obj.get("format") != BUSMAP_FORMAT:
        raise BusMapError(f"{where}: not a {BUSMAP_FORMAT!r} file")
    if obj.get("version") != BUSMAP_VERSION:
        raise BusMapError(f"{where}: version {obj.get('version')!r} (this program reads {BUSMAP_VERSION})")
    wires_raw = obj.get("wires")
    if not isinstance(wires_raw, list) or not wires_raw:
        raise BusMapError(f"{where}: 'wires' must be a non-empty list")
    wires = []
    for i, w in enumerate(wires_raw):
        at = f"{where}: wires[{i}]"
        if not isinstance(w, dict):
            raise BusMapError(f"{at}: expected an object")
        buses = w.get("buses", [])
        dbc = w.get("dbc", [])
        if not isinstance(buses, list) or not all(isinstance(b, str) and b for b in buses):
            raise BusMapError(f"{at}: 'buses' must be a list of bus names")
        if not isinstance(dbc, list) or not all(isinstance(d, str) for d in dbc):
            raise BusMapError(f"{at}: 'dbc' must be a list of file names")
        wires.append(
            Wire(
                channel=_channel(w.get("channel"), at),
                buses=tuple(buses),
                dbc=tuple(dbc),
                interface=w.get("interface") if isinstance(w.get("interface"), str) else None,
                device_channel=str(w["device_channel"]) if w.get("device_channel") is not None else None,
            )
        )
    channels = [w.channel for w in wires]
    if len(set(map(repr, channels))) != len(channels):
        raise BusMapError(f"{where}: two wires have the same channel")
    origin = obj.get("time_origin_s")
    if origin is not None and (isinstance(origin, bool) or not isinstance(origin, int | float)):
        raise BusMapError(f"{where}: 'time_origin_s' must be a number or null")

    def count(key: str) -> int | None:
        v = obj.get(key)
        return v if isinstance(v, int) and not isinstance(v, bool) else None

    return BusMap(
        wires=tuple(wires),
        trace_format=str(obj.get("trace_format", "")),
        direction=str(obj.get("direction", "gateway")),
        time_origin_s=float(origin) if origin is not None else None,
        frames=count("frames"),
        dropped=count("dropped"),
        notes=tuple(str(n) for n in obj.get("notes", []) if isinstance(n, str)),
    )


def dbc_files_of(cfg: CanConfig, bus: str) -> tuple[str, ...]:
    """The DBC files describing the frames of bus ``bus`` (by the device groups the config puts on it)."""
    out: list[str] = []
    if bus in (cfg.drives.bus, cfg.ins.bus, cfg.gateway.bus):
        out += DBC_DRIVE
    if bus == cfg.cylinders.bus:
        out += DBC_LEG
    return tuple(dict.fromkeys(out))


def wires_of_config(cfg: CanConfig) -> list[Wire]:
    """One Wire per physical bus of ``cfg`` (channel left for the recorder to fill in)."""
    out = []
    for (interface, device_channel), names in cfg.physical_buses().items():
        dbc = tuple(dict.fromkeys(f for n in names for f in dbc_files_of(cfg, n)))
        out.append(Wire(None, tuple(names), dbc, interface, device_channel))
    return out


def gateway_sent_ids(cfg: CanConfig) -> frozenset[int]:
    """Standard ids of the frames the gateway transmits: NMT, SYNC, its status frame, every node's RPDO1."""
    ids = {COB_NMT, COB_SYNC, cfg.gateway.status_id}
    ids.update(rpdo_id(n, 1) for n in cfg.drives.nodes)
    ids.update(rpdo_id(n, 1) for leg in cfg.cylinders.nodes for n in leg)
    return frozenset(ids)


# ------------------------------------------------------------------------------------------- files


def trace_suffix(path: str | pathlib.Path) -> str:
    """Format extension of a path, lower case, ignoring a trailing ``.gz`` (``run.log.gz`` -> ``.log``)."""
    suffixes = [s.lower() for s in pathlib.Path(path).suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    return suffixes[-1] if suffixes else ""


def sidecar_path(trace: str | pathlib.Path) -> pathlib.Path:
    """``run.blf`` -> ``run.blf.buses.json``."""
    p = pathlib.Path(trace)
    return p.with_name(p.name + SIDECAR_SUFFIX)


def embed_line(suffix: str, bus_map: BusMap) -> str | None:
    """The comment line that carries the map inside an ``.asc`` / ``.trc`` file (None for other formats)."""
    text = json.dumps(bus_map.to_json(), separators=(",", ":"))
    if suffix == ".asc":
        return f"// {EMBED_TAG} {text}\n"
    if suffix == ".trc":
        return f";{EMBED_TAG} {text}\n"
    return None


def write_db_table(path: pathlib.Path, bus_map: BusMap) -> None:
    """Store the map in a table of its own inside an SQLite trace (python-can reads only ``messages``)."""
    con = sqlite3.connect(path)
    try:
        con.execute(f"CREATE TABLE IF NOT EXISTS {DB_TABLE} (json TEXT NOT NULL)")
        con.execute(f"DELETE FROM {DB_TABLE}")
        con.execute(f"INSERT INTO {DB_TABLE} (json) VALUES (?)", (bus_map.dumps(),))
        con.commit()
    finally:
        con.close()


def _embedded(path: pathlib.Path, suffix: str) -> Any | None:
    """The JSON embedded in ``path`` (last copy wins), or None."""
    if suffix == ".db":
        try:
            con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
            try:
                row = con.execute(f"SELECT json FROM {DB_TABLE} LIMIT 1").fetchone()
            finally:
                con.close()
        except sqlite3.Error:
            return None
        return json.loads(row[0]) if row else None
    prefix = {".asc": f"// {EMBED_TAG} ", ".trc": f";{EMBED_TAG} "}.get(suffix)
    if prefix is None or path.name.endswith(".gz"):
        return None
    found = None
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if line.startswith(prefix):
                found = line[len(prefix) :]
    return json.loads(found) if found else None


def read_bus_map(trace: str | pathlib.Path) -> BusMap | None:
    """The bus map of a trace: its sidecar, else the copy inside the file, else None (a foreign trace).

    A rotated piece (``run_2025-..._#001.blf``) without a sidecar of its own uses the one of ``run.blf``.
    Raises BusMapError when a map exists but is malformed.
    """
    p = pathlib.Path(trace)
    candidates = [sidecar_path(p)]
    stem, sep, _ = p.name.partition("_#")
    if sep and "_" in stem:
        base = stem.rsplit("_", 1)[0] + "".join(
            p.suffixes[-2:] if p.name.endswith(".gz") else p.suffixes[-1:]
        )
        candidates.append(sidecar_path(p.with_name(base)))
    for side in candidates:
        if side.is_file():
            try:
                return bus_map_from_json(json.loads(side.read_text(encoding="utf-8")), side.name)
            except (OSError, ValueError) as exc:
                raise BusMapError(f"{side.name}: cannot read the bus map: {exc}") from None
    suffix = trace_suffix(p)
    try:
        obj = _embedded(p, suffix)
    except (OSError, ValueError) as exc:
        raise BusMapError(f"{p.name}: cannot read the bus map inside the file: {exc}") from None
    return bus_map_from_json(obj, f"{p.name} (embedded)") if obj is not None else None


# ------------------------------------------------------------------------------------------ decode side


def config_for_map(cfg: CanConfig, bus_map: BusMap) -> tuple[CanConfig, dict[str | int | None, str]]:
    """The configuration a trace was recorded with, for its decode: ``cfg`` (node ids, scaling) with the
    buses as the map says (bus names that shared a wire share it again, so the codec decodes every alias
    of a wire), and the trace channel -> bus name map. BusMapError if the map names an unknown bus.
    """
    known = set(cfg.buses)
    buses: dict[str, BusConfig] = {}
    for k, w in enumerate(bus_map.wires):
        for name in w.buses:
            if name not in known:
                raise BusMapError(
                    f"the trace's bus map names bus {name!r}, which the configuration does not have "
                    f"({', '.join(sorted(known))}): decode it with the --config it was recorded with"
                )
            buses[name] = replace(cfg.buses[name], interface="trace", channel=f"wire{k}", kwargs={})
    for name, b in cfg.buses.items():  # configured buses the trace does not have: kept apart
        buses.setdefault(name, replace(b, interface="trace", channel=f"absent-{name}", kwargs={}))
    return replace(cfg, buses=buses), bus_map.bus_of_channel()


def describe(bus_map: BusMap) -> str:
    """One line per wire: ``channel 0 -> drive (drive_bus.dbc, ...)``."""
    lines = []
    for w in bus_map.wires:
        ch = "(none kept by the format)" if w.channel is None else repr(w.channel)
        names = "+".join(w.buses) or "(no configured bus)"
        lines.append(f"channel {ch} -> {names} ({', '.join(w.dbc) or 'no DBC'})")
    return "; ".join(lines)
