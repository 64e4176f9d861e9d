"""DBC codec: CAN frames <-> SI values, through cantools, with strict range checks.

Layouts come from the DBC files (``dbc/*.dbc``, templates ``DRIVE1_*``, ``LEG1_CYL1_*``, ``NMT``, ``SYNC``,
``GATEWAY_STATUS``, ``INSPVACMP``, ``GNSS_*``); ids and scaling constants come from :class:`CanConfig`.
Decoding never raises: a bad frame is counted in ``errors`` (a Counter by reason) and ``None`` is returned.
Encoders raise ``ValueError`` on out-of-range values (they are called by our own code). The frame list and
the exact API are in docs/can-interface.md.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import can
import cantools

from hil_gateway.can.cia402 import (
    COB_NMT,
    COB_SYNC,
    NMT_COMMAND_NAMES,
    NMT_STATE_NAMES,
    emcy_id,
    heartbeat_id,
    rpdo_id,
    sdo_rx_id,
    sdo_tx_id,
    tpdo_id,
)
from hil_gateway.can.config import CanConfig
from hil_gateway.can.crc import E2E_COUNTER_MODULO, E2eCounterCheck, e2e_p01_protect, e2e_p01_reject_reason
from hil_gateway.can.fastpacket import FastPacketAssembler, split
from hil_gateway.resources import dbc_dir

PGN_POSITION_RAPID = 129025
PGN_COG_SOG_RAPID = 129026
TWO_PI = 2.0 * math.pi

MODES = {0: "init", 1: "ready", 2: "running", 3: "degraded", 4: "stopped", 5: "fault"}
BEHAVIOURS = {0: "track", 1: "widen", 2: "raise", 3: "restore", 4: "bypass", 5: "hold", 255: "other"}
COG_REFERENCES = {0: "true", 1: "magnetic", 2: "error", 3: "null"}
_tpdo2_id = partial(tpdo_id, pdo=2)
# (COB-ID of a node, DBC message suffix, frame kind) of the frames each node sends or receives: its PDOs,
# then the CiA 301 frames every node has (EMCY, heartbeat, SDO both ways)
_DRIVE_PDO_FRAMES = (
    (rpdo_id, "RPDO1", "drive_command"),
    (tpdo_id, "TPDO1", "drive_status"),
    (_tpdo2_id, "TPDO2", "drive_motion"),
)
_CYL_PDO_FRAMES = ((rpdo_id, "RPDO1", "cylinder_command"), (tpdo_id, "TPDO1", "cylinder_status"))
_NODE_FRAMES = (
    (emcy_id, "EMCY", "emcy"),
    (heartbeat_id, "HEARTBEAT", "heartbeat"),
    (sdo_rx_id, "SDO_RX", "sdo_request"),
    (sdo_tx_id, "SDO_TX", "sdo_response"),
)
# frame kind -> (DBC template, COB-ID of a node, word signal, value signal) of the word + value PDOs
_WORD_PDOS: dict[str, tuple[str, Callable[[int], int], str, str]] = {
    "drive_command": ("DRIVE1_RPDO1", rpdo_id, "Controlword", "TargetTorque"),
    "drive_status": ("DRIVE1_TPDO1", tpdo_id, "Statusword", "TorqueActual"),
    "cylinder_command": ("LEG1_CYL1_RPDO1", rpdo_id, "Controlword", "TargetPosition"),
    "cylinder_status": ("LEG1_CYL1_TPDO1", tpdo_id, "Statusword", "PositionActual"),
}
TEMPLATES = (
    "NMT",
    "SYNC",
    "GATEWAY_STATUS",
    "DRIVE1_RPDO1",
    "DRIVE1_TPDO1",
    "DRIVE1_TPDO2",
    "DRIVE1_EMCY",
    "DRIVE1_HEARTBEAT",
    "DRIVE1_SDO_RX",
    "DRIVE1_SDO_TX",
    "LEG1_CYL1_RPDO1",
    "LEG1_CYL1_TPDO1",
    "LEG1_CYL1_EMCY",
    "LEG1_CYL1_HEARTBEAT",
    "LEG1_CYL1_SDO_RX",
    "LEG1_CYL1_SDO_TX",
    "INSPVACMP",
    "GNSS_POSITION_RAPID",
    "GNSS_COG_SOG_RAPID",
)


@dataclass(frozen=True)
class Decoded:
    """One decoded frame (or one reassembled fast packet); units in the signal names, SI inside."""

    frame: str
    kind: str
    device: str
    node: int | None
    index: tuple[int, ...]
    bus: str
    signals: dict[str, Any]
    timestamp_s: float


@dataclass(frozen=True)
class _Route:
    template: Any  # cantools Message
    frame: str
    kind: str
    device: str
    node: int | None
    index: tuple[int, ...]


class _Layout:
    """Raw integer bounds of one DBC message's signals (from the DBC [min|max] and the bit width)."""

    def __init__(self, message: Any) -> None:
        self.message = message
        self.bounds: dict[str, tuple[int, int]] = {}
        for s in message.signals:
            lo_t, hi_t = (
                (-(2 ** (s.length - 1)), 2 ** (s.length - 1) - 1) if s.is_signed else (0, 2**s.length - 1)
            )
            lo, hi = lo_t, hi_t
            if s.minimum is not None:
                lo = max(lo, math.ceil((s.minimum - s.offset) / s.scale - 1e-6))
            if s.maximum is not None:
                hi = min(hi, math.floor((s.maximum - s.offset) / s.scale + 1e-6))
            self.bounds[s.name] = (lo, hi)
        self.scales = {s.name: (float(s.scale), float(s.offset)) for s in message.signals}
        self._names, self._struct = byte_aligned_struct(message)

    def decode(self, data: bytes) -> dict[str, int]:
        """Raw integer of every signal (what ``message.decode(data, scaling=False)`` gives)."""
        if self._struct is not None:
            return dict(zip(self._names, self._struct.unpack(data), strict=True))
        return self.message.decode(data, decode_choices=False, scaling=False)

    def out_of_range(self, raw: dict[str, int], checked_elsewhere: tuple[str, ...] = ()) -> str | None:
        """The first signal outside its DBC range, or None (``checked_elsewhere``: signals with a
        more specific check of their own, e.g. the E2E counter)."""
        for name, value in raw.items():
            if name in checked_elsewhere:
                continue
            lo, hi = self.bounds[name]
            if not lo <= value <= hi:
                return name
        return None

    def phys(self, raw: dict[str, int], name: str) -> float:
        scale, offset = self.scales[name]
        return raw[name] * scale + offset

    def raw(self, name: str, value: float, what: str) -> int:
        """Physical DBC-unit value -> raw integer, ValueError if not finite or out of the DBC range."""
        if not math.isfinite(value):
            raise ValueError(f"{self.message.name}.{name} ({what}): value {value!r} is not finite")
        scale, offset = self.scales[name]
        r = round((value - offset) / scale)
        lo, hi = self.bounds[name]
        if not lo <= r <= hi:
            raise ValueError(
                f"{self.message.name}.{name} ({what}): {value!r} -> raw {r} outside the DBC range "
                f"[{lo * scale + offset:g}, {hi * scale + offset:g}] "
                f"{self.message.get_signal_by_name(name).unit}"
            )
        return r

    def encode(self, raw: dict[str, int]) -> bytes:
        """Data bytes of the raw signal integers (unused bits 0), as cantools' ``message.encode``."""
        if self._struct is not None:
            try:
                return self._struct.pack(*[raw[n] for n in self._names])
            except (struct.error, KeyError):
                pass  # a value that does not fit its field: cantools says how (callers check ranges first)
        return bytes(self.message.encode(raw, scaling=False, padding=False, strict=False))


_STRUCT_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h"}
_STRUCT_CODES |= {(32, False): "I", (32, True): "i", (64, False): "Q", (64, True): "q"}


def byte_aligned_struct(message: Any) -> tuple[tuple[str, ...], struct.Struct | None]:
    """(signal names, ``struct.Struct``) packing the message like cantools when every signal is a plain
    little-endian integer of 8/16/32/64 bits on a byte boundary (the PDOs, SDO, heartbeat, EMCY, status);
    (names, None) for any other layout (the INS frames' 40-bit fields), which cantools keeps doing.

    The struct is the DBC's layout read once: gaps are pad bytes, so encoding leaves unused bits 0."""
    sigs = sorted(message.signals, key=lambda sig: sig.start)
    names = tuple(sig.name for sig in sigs)
    fmt, pos = "<", 0
    for sig in sigs:
        code = _STRUCT_CODES.get((sig.length, bool(sig.is_signed)))
        plain = sig.byte_order == "little_endian" and not sig.is_float and sig.multiplexer_ids is None
        if code is None or not plain or sig.start % 8 or sig.start < pos or sig.is_multiplexer:
            return names, None
        fmt += "x" * ((sig.start - pos) // 8) + code
        pos = sig.start + sig.length
    if pos > 8 * message.length:
        return names, None
    fmt += "x" * (message.length - pos // 8)
    return names, struct.Struct(fmt)


def _wrap_int32(value: int) -> int:
    return ((value + 2**31) % 2**32) - 2**31


def _lookup(table: dict[int, str], value: int | str, what: str) -> int:
    if isinstance(value, str):
        for k, v in table.items():
            if v == value:
                return k
        raise ValueError(f"{what}: unknown name {value!r}; known: {sorted(table.values())}")
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{what}: expected an int or a name, got {value!r}")
    return value


def j1939_fields(can_id: int) -> tuple[int, int, int]:
    """(priority, PGN, source address) of a 29-bit J1939 id; PDU1 PGNs have their destination masked."""
    priority = (can_id >> 26) & 0x7
    pgn = (can_id >> 8) & 0x3FFFF
    if (pgn >> 8) & 0xFF < 240:
        pgn &= 0x3FF00
    return priority, pgn, can_id & 0xFF


WORD_PREFIXES = {"SW": "Statusword", "CW": "Controlword"}  # DBC bit signals SW_* / CW_* -> 16-bit word


def codec_view(message: Any) -> Any:
    """The message as the codec works on it: the CiA 402 statusword / controlword bit signals (``SW_*``,
    ``CW_*``, which the DBC files carry with value tables for other tools) joined back into one 16-bit
    ``Statusword`` / ``Controlword`` signal at the same place; other messages unchanged.

    ValueError when the bit signals do not cover 16 contiguous bits exactly.
    """
    groups: dict[str, list[Any]] = {}
    rest = []
    for sig in message.signals:
        prefix = sig.name.split("_", 1)[0]
        if prefix in WORD_PREFIXES and "_" in sig.name:
            groups.setdefault(prefix, []).append(sig)
        else:
            rest.append(sig)
    if not groups:
        return message
    signals = list(rest)
    for prefix, bits in groups.items():
        start = min(b.start for b in bits)
        covered = sorted(b.start + i for b in bits for i in range(b.length))
        if covered != list(range(start, start + 16)) or any(b.byte_order != "little_endian" for b in bits):
            raise ValueError(f"DBC message {message.name}: the {prefix}_* bits do not make one 16-bit word")
        signals.append(cantools.database.can.Signal(WORD_PREFIXES[prefix], start, 16))
    return cantools.database.can.Message(
        frame_id=message.frame_id,
        name=message.name,
        length=message.length,
        signals=sorted(signals, key=lambda sig: sig.start),
        is_extended_frame=message.is_extended_frame,
        strict=True,
    )


def load_dbc_messages(folder: Path | None = None) -> dict[str, Any]:
    """All messages of ``folder/*.dbc`` by name (first definition wins)."""
    folder = Path(folder) if folder is not None else dbc_dir()
    files = sorted(folder.glob("*.dbc"))
    if not files:
        raise FileNotFoundError(f"no DBC files in {folder}")
    out: dict[str, Any] = {}
    for f in files:
        for m in cantools.database.load_file(str(f), strict=True).messages:
            out.setdefault(m.name, m)
    return out


class Codec:
    """Encode/decode every frame of docs/can-interface.md; one instance per side (gateway, emulator)."""

    def __init__(self, cfg: CanConfig, dbc_folder: Path | None = None) -> None:
        self.cfg = cfg
        self.errors: Counter = Counter()
        self.ignored: Counter = Counter()
        msgs = load_dbc_messages(dbc_folder)
        missing = [t for t in TEMPLATES if t not in msgs]
        if missing:
            raise ValueError(f"DBC files lack the template message(s) {missing}")
        self._lay = {t: _Layout(codec_view(msgs[t])) for t in TEMPLATES}
        self._check_layouts()
        self._routes: dict[str, dict[int, _Route]] = {name: {} for name in cfg.buses}
        self._ext: dict[str, dict[int, str]] = {name: {} for name in cfg.buses}
        self._build_routes()
        self._fast = FastPacketAssembler(cfg.ins.fast_packet_timeout_s, self.errors)
        self._status_check = E2eCounterCheck()
        self._status_counter = 0
        self._fp_seq = 0
        d = cfg.drives
        self._inc_per_wheel_rad = d.gear_ratio * d.encoder_increments_per_rev / TWO_PI
        self._vel_per_wheel_radps = (
            self._inc_per_wheel_rad
            if d.velocity_unit == "increments_per_second"
            else d.gear_ratio * 60.0 / TWO_PI
        )
        self._drive_nodes = {n: i + 1 for i, n in enumerate(d.nodes)}
        self._cyl_nodes = {
            n: (li + 1, ci + 1) for li, leg in enumerate(cfg.cylinders.nodes) for ci, n in enumerate(leg)
        }

    # ----------------------------------------------------------------- setup
    def _check_layouts(self) -> None:
        expect = {
            "DRIVE1_RPDO1": ({"Controlword", "TargetTorque"}, 4),
            "DRIVE1_TPDO1": ({"Statusword", "TorqueActual"}, 4),
            "DRIVE1_TPDO2": ({"VelocityActual", "PositionActual"}, 8),
            "LEG1_CYL1_RPDO1": ({"Controlword", "TargetPosition"}, 6),
            "LEG1_CYL1_TPDO1": ({"Statusword", "PositionActual"}, 6),
            "GATEWAY_STATUS": ({"CRC", "Counter", "Mode", "Gamma", "Behaviour", "SolveTime", "SolverOk"}, 8),
            "INSPVACMP": (None, 34),
            "SYNC": (set(), 0),
        }
        for name, (signals, length) in expect.items():
            m = self._lay[name].message
            if m.length != length or (signals is not None and {s.name for s in m.signals} != signals):
                raise ValueError(f"DBC message {name} does not have the layout the codec expects")

    def _build_routes(self) -> None:
        cfg = self.cfg

        def add(bus: str, cob: int, route: _Route) -> None:
            for alias in cfg.aliases(bus):
                self._routes[alias][cob] = route

        for bus in cfg.sync_buses():
            add(bus, COB_NMT, _Route(self._lay["NMT"].message, "NMT", "nmt", "gateway", None, ()))
            add(bus, COB_SYNC, _Route(self._lay["SYNC"].message, "SYNC", "sync", "gateway", None, ()))
        g = cfg.gateway
        add(
            g.bus,
            g.status_id,
            _Route(
                self._lay["GATEWAY_STATUS"].message, "GATEWAY_STATUS", "gateway_status", "gateway", None, ()
            ),
        )
        # (bus, node id, DBC template prefix, frame prefix, device, index, PDO frames) of every node
        nodes = [
            (cfg.drives.bus, node, "DRIVE1", f"DRIVE{i}", f"drive{i}", (i,), _DRIVE_PDO_FRAMES)
            for i, node in enumerate(cfg.drives.nodes, start=1)
        ]
        cyl = cfg.cylinders
        nodes += [
            (cyl.bus, node, "LEG1_CYL1", f"LEG{li}_CYL{ci}", f"leg{li}.cyl{ci}", (li, ci), _CYL_PDO_FRAMES)
            for li, leg in enumerate(cyl.nodes, start=1)
            for ci, node in enumerate(leg, start=1)
        ]
        for bus, node, template, name, device, index, pdos in nodes:
            for cob_of, suffix, kind in pdos + _NODE_FRAMES:
                tpl = self._lay[f"{template}_{suffix}"].message
                add(bus, cob_of(node), _Route(tpl, f"{name}_{suffix}", kind, device, node, index))
        for alias in cfg.aliases(cfg.ins.bus):
            self._ext[alias].update(
                {
                    cfg.ins.inspvacmp_pgn: "INSPVACMP",
                    PGN_POSITION_RAPID: "GNSS_POSITION_RAPID",
                    PGN_COG_SOG_RAPID: "GNSS_COG_SOG_RAPID",
                }
            )

    # ----------------------------------------------------------------- helpers
    def drive_node(self, wheel: int) -> int:
        """Node id of the drive of wheel W``wheel`` (1..4)."""
        if not 1 <= wheel <= len(self.cfg.drives.nodes):
            raise ValueError(f"wheel {wheel} outside 1..{len(self.cfg.drives.nodes)}")
        return self.cfg.drives.nodes[wheel - 1]

    def cylinder_node(self, leg: int, cylinder: int) -> int:
        """Node id of cylinder ``cylinder`` (1..6) of leg ``leg`` (1..4)."""
        nodes = self.cfg.cylinders.nodes
        if not (1 <= leg <= len(nodes) and 1 <= cylinder <= len(nodes[leg - 1])):
            raise ValueError(f"leg {leg} / cylinder {cylinder} outside 1..4 / 1..6")
        return nodes[leg - 1][cylinder - 1]

    def reset_counters(self) -> None:
        """Clear ``errors`` and ``ignored``."""
        self.errors.clear()
        self.ignored.clear()

    # ----------------------------------------------------------------- decode
    def decode(self, msg: can.Message, bus: str) -> Decoded | None:
        """Decode one frame received on bus ``bus``; None if dropped (counted) or a fast packet is pending."""
        try:
            return self._decode(msg, bus)
        except Exception:  # noqa: BLE001 - last line of defence: never raise into the caller's loop
            self.errors["decode_error"] += 1
            return None

    def _decode(self, msg: can.Message, bus: str) -> Decoded | None:
        if msg.is_error_frame:
            self.errors["error_frame"] += 1
            return None
        if msg.is_remote_frame:
            self.errors["remote_frame"] += 1
            return None
        if bus not in self._routes:
            self.errors["unknown_bus"] += 1
            return None
        data = bytes(msg.data) if msg.data is not None else b""
        if msg.dlc is not None and msg.dlc != len(data) and not msg.is_fd:
            self.errors["bad_length"] += 1
            return None
        stamp = float(msg.timestamp or 0.0)
        if msg.is_extended_id:
            return self._decode_extended(msg.arbitration_id, data, bus, stamp)
        route = self._routes[bus].get(msg.arbitration_id)
        if route is None:
            self.errors["unknown_id"] += 1
            return None
        layout = self._lay_of(route.template)
        if len(data) != route.template.length:
            self.errors["bad_length"] += 1
            return None
        protected = route.kind == "gateway_status"
        if protected:  # integrity first (autosar-e2e's profile 1 check): a corrupt frame says nothing more
            reason = e2e_p01_reject_reason(data, self.cfg.gateway.status_data_id)
            if reason is not None:
                self.errors[reason] += 1
                return None
        raw = self._raw_decode(layout, data, ("Counter",) if protected else ())
        if raw is None:
            return None
        signals = self._to_si(route.kind, layout, raw, data)
        if signals is None:
            return None
        return Decoded(route.frame, route.kind, route.device, route.node, route.index, bus, signals, stamp)

    def _lay_of(self, template: Any) -> _Layout:
        return self._lay[template.name]

    def _raw_decode(
        self, layout: _Layout, data: bytes, checked_elsewhere: tuple[str, ...] = ()
    ) -> dict[str, int] | None:
        raw = layout.decode(data)
        if layout.out_of_range(raw, checked_elsewhere) is not None:
            self.errors["out_of_range"] += 1
            return None
        return raw

    def _decode_extended(self, can_id: int, data: bytes, bus: str, stamp: float) -> Decoded | None:
        _prio, pgn, sa = j1939_fields(can_id)
        name = self._ext[bus].get(pgn)
        if name is None:
            self.errors["unknown_id"] += 1
            return None
        if sa != self.cfg.ins.source_address:
            self.ignored["foreign_source"] += 1
            return None
        layout = self._lay[name]
        if name == "INSPVACMP":
            payload = self._fast.feed((bus, sa, pgn), data, stamp, expected_length=layout.message.length)
            if payload is None:
                return None
            data = payload
        elif len(data) != layout.message.length:
            self.errors["bad_length"] += 1
            return None
        raw = self._raw_decode(layout, data)
        if raw is None:
            return None
        kind = {"INSPVACMP": "ins_pva", "GNSS_POSITION_RAPID": "gnss_position"}.get(name, "gnss_cog_sog")
        signals = self._to_si(kind, layout, raw, data)
        if signals is None:
            return None
        return Decoded(name, kind, "ins", sa, (), bus, signals, stamp)

    def _to_si(self, kind: str, lay: _Layout, raw: dict[str, int], data: bytes) -> dict[str, Any] | None:
        d = self.cfg.drives
        p = lay.phys
        if kind in ("drive_command", "drive_status"):
            _template, _cob_of, word, key = _WORD_PDOS[kind]
            return {
                word.lower(): raw[word],
                "torque_nm": p(raw, key) / 1000.0 * d.rated_torque_nm,
            }
        if kind == "drive_motion":
            w = p(raw, "VelocityActual") / self._vel_per_wheel_radps
            return {
                "wheel_speed_radps": w,
                "motor_speed_radps": w * d.gear_ratio,
                "wheel_angle_rad": p(raw, "PositionActual") / self._inc_per_wheel_rad,
            }
        if kind in ("cylinder_command", "cylinder_status"):
            _template, _cob_of, word, key = _WORD_PDOS[kind]
            return {
                word.lower(): raw[word],
                "position_m": p(raw, key) / self.cfg.cylinders.increments_per_m,
            }
        if kind in ("sdo_request", "sdo_response"):  # raw protocol fields (hil_gateway.can.sdo parses them)
            return {
                "command": raw["Command"],
                "index": raw["Index"],
                "subindex": raw["SubIndex"],
                "data": raw["Data"],
            }
        if kind == "heartbeat":
            state = raw["NMTState"]
            return {"state": state, "state_name": NMT_STATE_NAMES.get(state, "unknown")}
        if kind == "emcy":
            return {
                "error_code": raw["ErrorCode"],
                "error_register": raw["ErrorRegister"],
                "manufacturer": raw["ManufacturerError"],
            }
        if kind == "sync":
            return {}
        if kind == "nmt":
            cmd = raw["Command"]
            if cmd not in NMT_COMMAND_NAMES:
                self.errors["out_of_range"] += 1
                return None
            return {"command": cmd, "command_name": NMT_COMMAND_NAMES[cmd], "target_node": raw["NodeId"]}
        if kind == "gateway_status":
            return self._status_si(raw, data)
        if kind == "ins_pva":
            rad = math.radians
            return {
                "gps_week_time_s": p(raw, "MessageTime"),
                "ins_status": raw["INSStatus"],
                "position_type": raw["PositionType"],
                "latitude_deg": p(raw, "Latitude"),
                "longitude_deg": p(raw, "Longitude"),
                "height_m": p(raw, "Height"),
                "vel_north_mps": p(raw, "NorthVelocity"),
                "vel_east_mps": p(raw, "EastVelocity"),
                "vel_up_mps": p(raw, "UpVelocity"),
                "roll_rad": rad(p(raw, "Roll")),
                "pitch_rad": rad(p(raw, "Pitch")),
                "azimuth_rad": rad(p(raw, "Azimuth")),
                "azimuth_rate_radps": rad(p(raw, "AzimuthRate")),
            }
        if kind == "gnss_position":
            return {"latitude_deg": p(raw, "Latitude"), "longitude_deg": p(raw, "Longitude")}
        if kind == "gnss_cog_sog":
            return {
                "sid": raw["SID"],
                "cog_reference": COG_REFERENCES[raw["COGReference"]],
                "cog_rad": p(raw, "COG"),
                "sog_mps": p(raw, "SOG"),
            }
        self.errors["decode_error"] += 1
        return None

    def _status_si(self, raw: dict[str, int], data: bytes) -> dict[str, Any] | None:
        verdict = self._status_check.check(raw["Counter"])
        if verdict not in ("ok", "initial"):
            self.errors[verdict] += 1
            return None
        if raw["Mode"] not in MODES or raw["Behaviour"] not in BEHAVIOURS:
            self.errors["out_of_range"] += 1
            return None
        return {
            "mode": MODES[raw["Mode"]],
            "gamma": raw["Gamma"],
            "behaviour": BEHAVIOURS[raw["Behaviour"]],
            "solve_s": raw["SolveTime"] * 1e-4,
            "solver_ok": bool(raw["SolverOk"]),
            "counter": raw["Counter"],
        }

    # ----------------------------------------------------------------- encode
    @staticmethod
    def _msg(cob: int, data: bytes, extended: bool = False) -> can.Message:
        return can.Message(arbitration_id=cob, data=data, is_extended_id=extended, dlc=len(data))

    @staticmethod
    def _word(value: int, what: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFFFF:
            raise ValueError(f"{what}: {value!r} is not a 16-bit unsigned integer")
        return value

    def _check_node(self, node: int, table: dict, what: str) -> None:
        if node not in table:
            raise ValueError(f"{what}: node {node!r} is not configured (configured: {sorted(table)})")

    def encode_nmt(self, command: int | str, node: int = 0) -> can.Message:
        """NMT node control; ``node`` 0 addresses all nodes."""
        lay = self._lay["NMT"]
        cmd = _lookup(NMT_COMMAND_NAMES, command, "NMT command")
        if cmd not in NMT_COMMAND_NAMES:
            raise ValueError(f"NMT command {cmd} unknown; known: {NMT_COMMAND_NAMES}")
        raw = {"Command": lay.raw("Command", cmd, "command"), "NodeId": lay.raw("NodeId", node, "node id")}
        return self._msg(COB_NMT, lay.encode(raw))

    def encode_sync(self) -> can.Message:
        """SYNC (no counter, 0 data bytes)."""
        return self._msg(COB_SYNC, b"")

    def _encode_word_pdo(self, kind: str, node: int, word: int, value: float, what: str) -> can.Message:
        """RPDO1/TPDO1 of ``_WORD_PDOS[kind]``: a 16-bit control/status word plus one value in DBC units."""
        template, cob_of, word_signal, value_signal = _WORD_PDOS[kind]
        lay = self._lay[template]
        raw = {
            word_signal: self._word(word, word_signal.lower()),
            value_signal: lay.raw(value_signal, value, what),
        }
        return self._msg(cob_of(node), lay.encode(raw))

    def _permille(self, torque_nm: float) -> float:
        """N m at the motor shaft -> per mille of the rated torque (0x6071 / 0x6077 unit)."""
        return torque_nm / self.cfg.drives.rated_torque_nm * 1000.0

    def encode_drive_command(self, node: int, controlword: int, torque_nm: float) -> can.Message:
        """RPDO1: controlword + target torque (N m at the motor shaft -> per mille of rated torque)."""
        self._check_node(node, self._drive_nodes, "drive command")
        what = f"torque {torque_nm!r} N m"
        return self._encode_word_pdo("drive_command", node, controlword, self._permille(torque_nm), what)

    def encode_drive_status(self, node: int, statusword: int, torque_nm: float) -> can.Message:
        """TPDO1 (emulator side): statusword + torque actual (N m at the motor shaft)."""
        self._check_node(node, self._drive_nodes, "drive status")
        what = f"torque {torque_nm!r} N m"
        return self._encode_word_pdo("drive_status", node, statusword, self._permille(torque_nm), what)

    def encode_drive_motion(self, node: int, wheel_speed_radps: float, wheel_angle_rad: float) -> can.Message:
        """TPDO2 (emulator side): velocity + position actual from wheel speed (rad/s) and wheel angle (rad).

        The position is quantised to encoder increments and wraps modulo 2^32 as a real encoder counter.
        """
        self._check_node(node, self._drive_nodes, "drive motion")
        lay = self._lay["DRIVE1_TPDO2"]
        if not math.isfinite(wheel_angle_rad):
            raise ValueError(f"wheel angle {wheel_angle_rad!r} is not finite")
        pos = _wrap_int32(round(wheel_angle_rad * self._inc_per_wheel_rad))
        raw = {
            "VelocityActual": lay.raw(
                "VelocityActual",
                wheel_speed_radps * self._vel_per_wheel_radps,
                f"wheel speed {wheel_speed_radps!r}",
            ),
            "PositionActual": pos,
        }
        return self._msg(_tpdo2_id(node), lay.encode(raw))

    def encode_cylinder_command(self, node: int, controlword: int, position_m: float) -> can.Message:
        """RPDO1: controlword + target position (m of elongation -> increments)."""
        self._check_node(node, self._cyl_nodes, "cylinder command")
        inc = position_m * self.cfg.cylinders.increments_per_m
        return self._encode_word_pdo("cylinder_command", node, controlword, inc, f"position {position_m!r} m")

    def encode_cylinder_status(self, node: int, statusword: int, position_m: float) -> can.Message:
        """TPDO1 (emulator side): statusword + position actual (m)."""
        self._check_node(node, self._cyl_nodes, "cylinder status")
        inc = position_m * self.cfg.cylinders.increments_per_m
        return self._encode_word_pdo("cylinder_status", node, statusword, inc, f"position {position_m!r} m")

    def _any_node(self, node: int, what: str) -> None:
        if node not in self._drive_nodes and node not in self._cyl_nodes:
            raise ValueError(f"{what}: node {node!r} is neither a configured drive nor a cylinder")

    def encode_heartbeat(self, node: int, state: int | str) -> can.Message:
        """Heartbeat of ``node``: state 0/"boot_up", 4/"stopped", 5/"operational", 127/"pre_operational"."""
        self._any_node(node, "heartbeat")
        lay = self._lay["DRIVE1_HEARTBEAT"]
        s = _lookup(NMT_STATE_NAMES, state, "heartbeat state")
        return self._msg(heartbeat_id(node), lay.encode({"NMTState": lay.raw("NMTState", s, "state")}))

    def encode_emcy(
        self, node: int, error_code: int, error_register: int, manufacturer: int = 0
    ) -> can.Message:
        """EMCY of ``node`` (CiA 301 error code, error register 0x1001, 5 manufacturer bytes)."""
        self._any_node(node, "EMCY")
        lay = self._lay["DRIVE1_EMCY"]
        raw = {
            "ErrorCode": lay.raw("ErrorCode", error_code, "error code"),
            "ErrorRegister": lay.raw("ErrorRegister", error_register, "error register"),
            "ManufacturerError": lay.raw("ManufacturerError", manufacturer, "manufacturer field"),
        }
        return self._msg(emcy_id(node), lay.encode(raw))

    def encode_gateway_status(
        self, mode: str | int, gamma: int, behaviour: str | int, solve_s: float = 0.0, solver_ok: bool = True
    ) -> can.Message:
        """GATEWAY_STATUS with the next E2E counter and the CRC; solve time saturates at 6553.5 ms."""
        lay = self._lay["GATEWAY_STATUS"]
        m = _lookup(MODES, mode, "gateway mode")
        b = _lookup(BEHAVIOURS, behaviour, "behaviour")
        if m not in MODES or b not in BEHAVIOURS:
            raise ValueError(f"gateway status: mode {mode!r} / behaviour {behaviour!r} not in the DBC tables")
        if gamma not in (0, 1):
            raise ValueError(f"gamma must be 0 or 1, got {gamma!r}")
        if not math.isfinite(solve_s) or solve_s < 0:
            raise ValueError(f"solve_s must be a finite non-negative time, got {solve_s!r}")
        raw = {
            "CRC": 0,
            "Counter": self._status_counter,
            "Mode": m,
            "Gamma": int(gamma),
            "Behaviour": b,
            "SolveTime": min(round(solve_s * 1e4), 0xFFFF),
            "SolverOk": 1 if solver_ok else 0,
        }
        body = bytearray(lay.encode(raw))
        e2e_p01_protect(body, self.cfg.gateway.status_data_id)
        self._status_counter = (self._status_counter + 1) % E2E_COUNTER_MODULO
        return self._msg(self.cfg.gateway.status_id, bytes(body))

    def _j1939(self, priority: int, pgn: int) -> int:
        return (priority << 26) | (pgn << 8) | self.cfg.ins.source_address

    def encode_ins_pva(
        self,
        *,
        gps_week_time_s: float,
        latitude_deg: float,
        longitude_deg: float,
        height_m: float,
        vel_north_mps: float,
        vel_east_mps: float,
        vel_up_mps: float,
        roll_rad: float,
        pitch_rad: float,
        azimuth_rad: float,
        azimuth_rate_radps: float,
        ins_status: int = 3,
        position_type: int = 56,
    ) -> list[can.Message]:
        """INSPVACMP as NMEA 2000 fast-packet frames (5 frames of 8 bytes), in sending order.

        Azimuth is reduced modulo 360 deg, roll and longitude to [-180, 180) deg (angles are periodic; the
        40-bit longitude cannot hold +180 deg itself); everything else out of the DBC range raises ValueError.
        """
        lay = self._lay["INSPVACMP"]
        roll_deg = (math.degrees(roll_rad) + 180.0) % 360.0 - 180.0
        az_deg = math.degrees(azimuth_rad) % 360.0
        lon_deg = (longitude_deg + 180.0) % 360.0 - 180.0 if math.isfinite(longitude_deg) else longitude_deg
        if lon_deg >= 180.0 - 0.5 * lay.scales["Longitude"][0]:  # would round to raw 2^39 = +180 deg
            lon_deg -= 360.0
        values = {
            "MessageTime": (gps_week_time_s, "gps_week_time_s"),
            "INSStatus": (ins_status, "ins_status"),
            "PositionType": (position_type, "position_type"),
            "Latitude": (latitude_deg, "latitude_deg"),
            "Longitude": (lon_deg, "longitude_deg"),
            "Height": (height_m, "height_m"),
            "NorthVelocity": (vel_north_mps, "vel_north_mps"),
            "EastVelocity": (vel_east_mps, "vel_east_mps"),
            "UpVelocity": (vel_up_mps, "vel_up_mps"),
            "Roll": (roll_deg, "roll_rad"),
            "Pitch": (math.degrees(pitch_rad), "pitch_rad"),
            "Azimuth": (az_deg, "azimuth_rad"),
            "AzimuthRate": (math.degrees(azimuth_rate_radps), "azimuth_rate_radps"),
        }
        raw = {k: lay.raw(k, v, what) for k, (v, what) in values.items()}
        if raw["Azimuth"] == 36000:  # 359.996 deg rounds up to 360.00: same angle as 0
            raw["Azimuth"] = 0
        payload = lay.encode(raw)
        seq = self._fp_seq
        self._fp_seq = (self._fp_seq + 1) % 8
        cob = self._j1939(self.cfg.ins.inspvacmp_priority, self.cfg.ins.inspvacmp_pgn)
        return [self._msg(cob, frame, extended=True) for frame in split(payload, seq)]

    def encode_gnss_position(self, latitude_deg: float, longitude_deg: float) -> can.Message:
        """PGN 129025 position rapid update."""
        lay = self._lay["GNSS_POSITION_RAPID"]
        raw = {
            "Latitude": lay.raw("Latitude", latitude_deg, "latitude_deg"),
            "Longitude": lay.raw("Longitude", longitude_deg, "longitude_deg"),
        }
        return self._msg(
            self._j1939(self.cfg.ins.position_priority, PGN_POSITION_RAPID), lay.encode(raw), True
        )

    def encode_gnss_cog_sog(self, cog_rad: float, sog_mps: float, sid: int = 0) -> can.Message:
        """PGN 129026 COG and SOG rapid update (true COG, reduced modulo 2 pi); reserved bits are 1."""
        lay = self._lay["GNSS_COG_SOG_RAPID"]
        if not math.isfinite(cog_rad):
            raise ValueError(f"cog_rad {cog_rad!r} is not finite")
        raw = {
            "SID": lay.raw("SID", sid, "sid"),
            "COGReference": 0,
            "COG": lay.raw("COG", cog_rad % TWO_PI, "cog_rad"),
            "SOG": lay.raw("SOG", sog_mps, "sog_mps"),
        }
        data = bytearray(lay.encode(raw))
        data[1] |= 0xFC  # 6 reserved bits
        data[6] = data[7] = 0xFF  # 16 reserved bits
        return self._msg(self._j1939(self.cfg.ins.cog_sog_priority, PGN_COG_SOG_RAPID), bytes(data), True)
