#!/usr/bin/env python3
"""Generate dbc/drive_bus.dbc and dbc/leg_bus.dbc from a CAN configuration (default: the shipped one).

Usage: ``python scripts/gen_dbc.py [--config gateway.toml] [--out dbc/]``. The committed DBC files are the
output for the default configuration; regenerate them only when node ids or the INS address/PGN change.
Layouts and their sources: docs/can-interface.md.

Also writes dbc/drive_bus_reassembled.dbc: the 34-byte INSPVACMP payload as it is after NMEA 2000
fast-packet reassembly (a J1939 parameter group of the same id). drive_bus.dbc describes the 8-byte pieces
on the wire (INSPVACMP_FP, multiplexed by the frame index), so a tool decoding the wire frames (``cantools
decode``) has a definition of the right length for every classic frame.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil_gateway.can import cia402  # noqa: E402
from hil_gateway.can.config import CanConfig, load_can_config  # noqa: E402
from hil_gateway.can.fastpacket import FIRST_FRAME_BYTES, NEXT_FRAME_BYTES, frame_count  # noqa: E402
from hil_gateway.can.novatel import INS_STATUS_NAMES, POSITION_TYPE_NAMES  # noqa: E402

SRC_CIA301 = "CiA 301 (CANopen application layer), predefined connection set"
SRC_CIA402 = "CiA 402 / IEC 61800-7-201 (drives and motion control profile)"
SRC_INSPVACMP = (
    "NovAtel OEM7 Commands and Logs Reference, INSPVACMP (message id 1889), "
    "docs.novatel.com/OEM7/Content/SPAN_Logs/INSPVACMP.htm; PGN set by PGNCONFIG "
    "(docs.novatel.com/OEM7/Content/Commands/PGNCONFIG.htm, factory default 130816 priority 7); "
    "NMEA 2000 fast packet: reassembled payload, the hil_gateway codec does the (dis)assembly"
)
SRC_129025 = (
    "NMEA 2000 PGN 129025 Position Rapid Update, single frame; field layout as in the public canboat "
    "PGN database (canboat.github.io/canboat/canboat.html)"
)
SRC_129026 = (
    "NMEA 2000 PGN 129026 COG and SOG Rapid Update, single frame; field layout as in the public canboat "
    "PGN database (canboat.github.io/canboat/canboat.html)"
)
MODES = {0: "init", 1: "ready", 2: "running", 3: "degraded", 4: "stopped", 5: "fault"}
BEHAVIOURS = {0: "track", 1: "widen", 2: "raise", 3: "restore", 4: "bypass", 5: "hold", 255: "other"}
COG_REFERENCE = {0: "true", 1: "magnetic", 2: "error", 3: "null"}


@dataclass
class Sig:
    name: str
    start: int
    bits: int
    signed: bool = False
    scale: float = 1
    offset: float = 0
    minimum: float | None = None
    maximum: float | None = None
    unit: str = ""
    comment: str = ""
    choices: dict[int, str] = field(default_factory=dict)
    mux: str = ""  # "M": the multiplexer signal; "m<k>": present when the multiplexer is k

    def limits(self) -> tuple[float, float]:
        if self.signed:
            lo, hi = -(2 ** (self.bits - 1)), 2 ** (self.bits - 1) - 1
        else:
            lo, hi = 0, 2**self.bits - 1
        if isinstance(self.scale, int) and isinstance(self.offset, int):  # exact integers, any width
            lo_p, hi_p = lo * self.scale + self.offset, hi * self.scale + self.offset
        else:
            lo_p, hi_p = lo * float(self.scale) + self.offset, hi * float(self.scale) + self.offset
        return (
            lo_p if self.minimum is None else self.minimum,
            hi_p if self.maximum is None else self.maximum,
        )


@dataclass
class Msg:
    name: str
    frame_id: int
    length: int
    sender: str
    receivers: list[str]
    signals: list[Sig]
    comment: str
    cycle_ms: int = 0
    extended: bool = False
    frame_format: str = ""  # VFrameFormat (default StandardCAN / ExtendedCAN from ``extended``)
    attributes: dict[str, str | int] = field(default_factory=dict)  # further message attributes


def _num(x: float) -> str:
    if isinstance(x, int):
        return str(x)
    if float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(float(x))


def j1939_id(priority: int, pgn: int, source: int) -> int:
    """29-bit J1939 identifier: priority (3 bits), PGN (18 bits), source address (8 bits)."""
    return (priority << 26) | (pgn << 8) | source


def canopen_common(cfg: CanConfig) -> list[Msg]:
    period_ms = round(cfg.control_period_s * 1000)
    return [
        Msg(
            "NMT",
            cia402.COB_NMT,
            2,
            "GATEWAY",
            [],
            [
                Sig(
                    "Command",
                    0,
                    8,
                    minimum=0,
                    maximum=130,
                    comment="NMT command specifier",
                    choices=cia402.NMT_COMMAND_NAMES,
                ),
                Sig("NodeId", 8, 8, minimum=0, maximum=127, comment="target node, 0 = all nodes"),
            ],
            f"NMT node control. Source: {SRC_CIA301}.",
        ),
        Msg(
            "SYNC",
            cia402.COB_SYNC,
            0,
            "GATEWAY",
            [],
            [],
            f"SYNC without counter, once per control period; synchronous PDOs follow. Source: {SRC_CIA301}.",
            period_ms,
        ),
    ]


def word_signals(prefix: str, fields: tuple[cia402.WordField, ...], what: str) -> list[Sig]:
    """The 16 bits of a statusword / controlword as named bit signals with value tables (the codec joins
    them back into the word)."""
    return [
        Sig(
            f"{prefix}_{f.name}",
            f.bit,
            f.length,
            comment=f"{what} bit {f.bit}: {f.comment}",
            choices=f.choices,
        )
        if f.length == 1
        else Sig(
            f"{prefix}_{f.name}",
            f.bit,
            f.length,
            comment=f"{what} bits {f.bit}-{f.bit + f.length - 1}: {f.comment}",
            choices=f.choices,
        )
        for f in fields
    ]


def canopen_device(prefix: str, node: int, kind: str, cfg: CanConfig, receivers: list[str]) -> list[Msg]:
    period_ms = round(cfg.control_period_s * 1000)
    dev = prefix
    msgs: list[Msg] = []
    cw = word_signals("CW", cia402.CONTROLWORD_FIELDS, "0x6040 controlword")
    sw = word_signals("SW", cia402.STATUSWORD_FIELDS, "0x6041 statusword")

    def rpdo1(length: int, target: Sig, mode: str) -> Msg:
        text = f"RPDO1, cyclic synchronous {mode}. Source: {SRC_CIA402}."
        return Msg(
            f"{prefix}_RPDO1",
            cia402.rpdo_id(node, 1),
            length,
            "GATEWAY",
            [dev],
            [*cw, target],
            text,
            period_ms,
        )

    def tpdo(n: int, length: int, sigs: list[Sig]) -> Msg:
        text = f"TPDO{n}, transmission type 1 (every SYNC). Source: {SRC_CIA402}."
        return Msg(
            f"{prefix}_TPDO{n}", cia402.tpdo_id(node, n), length, dev, receivers, sigs, text, period_ms
        )

    if kind == "drive":
        permille = {"minimum": -3000, "maximum": 3000, "unit": "permille"}
        torque_cmt = "0x6071 target torque, per mille of rated torque 0x6076"
        msgs.append(
            rpdo1(
                4,
                Sig("TargetTorque", 16, 16, True, **permille, comment=torque_cmt),
                "torque mode (0x6060 = 10)",
            )
        )
        actual_cmt = "0x6077 torque actual value, per mille of rated torque"
        msgs.append(tpdo(1, 4, [*sw, Sig("TorqueActual", 16, 16, True, **permille, comment=actual_cmt)]))
        vel_cmt = "0x606C velocity actual value, motor encoder increments per second"
        pos_cmt = "0x6064 position actual value, motor encoder increments, wraps modulo 2^32"
        motion = [
            Sig("VelocityActual", 0, 32, True, unit="inc/s", comment=vel_cmt),
            Sig("PositionActual", 32, 32, True, unit="inc", comment=pos_cmt),
        ]
        msgs.append(tpdo(2, 8, motion))
    else:
        target = Sig("TargetPosition", 16, 32, True, unit="inc", comment="0x607A target position")
        msgs.append(rpdo1(6, target, "position mode (0x6060 = 8)"))
        actual = Sig("PositionActual", 16, 32, True, unit="inc", comment="0x6064 position actual value")
        msgs.append(tpdo(1, 6, [*sw, actual]))
    hb_ms = round((cfg.drives if kind == "drive" else cfg.cylinders).heartbeat_period_s * 1000)
    msgs.append(
        Msg(
            f"{prefix}_EMCY",
            cia402.emcy_id(node),
            8,
            dev,
            receivers,
            [
                Sig(
                    "ErrorCode",
                    0,
                    16,
                    comment="emergency error code (CiA 301 / CiA 402)",
                    choices=cia402.EMCY_CODE_NAMES,
                ),
                Sig("ErrorRegister", 16, 8, comment="0x1001 error register"),
                Sig("ManufacturerError", 24, 40, comment="manufacturer specific error field"),
            ],
            f"EMCY, on event. Source: {SRC_CIA301}.",
        )
    )
    for name, cob, sender, rx, what in (
        ("SDO_RX", cia402.sdo_rx_id(node), "GATEWAY", [dev], "request to the node (client -> server)"),
        ("SDO_TX", cia402.sdo_tx_id(node), dev, receivers, "the node's answer (server -> client)"),
    ):
        msgs.append(
            Msg(
                f"{prefix}_{name}",
                cob,
                8,
                sender,
                rx,
                [
                    Sig("Command", 0, 8, comment="command specifier byte (ccs / scs, e, s, n bits)"),
                    Sig("Index", 8, 16, comment="object index (initiate, expedited and abort frames)"),
                    Sig("SubIndex", 24, 8, comment="object sub-index"),
                    Sig("Data", 32, 32, comment="expedited data or abort code (little-endian)"),
                ],
                f"SDO {what}, on demand (commissioning). The layout of initiate, expedited and abort "
                f"frames; a segment carries 7 data bytes after the command byte. Source: {SRC_CIA301}.",
            )
        )
    msgs.append(
        Msg(
            f"{prefix}_HEARTBEAT",
            cia402.heartbeat_id(node),
            1,
            dev,
            receivers,
            [
                Sig(
                    "NMTState",
                    0,
                    8,
                    minimum=0,
                    maximum=127,
                    comment="NMT state",
                    choices=cia402.NMT_STATE_NAMES,
                )
            ],
            f"Heartbeat (producer time 0x1017). Source: {SRC_CIA301}.",
            hb_ms,
        )
    )
    return msgs


def gateway_status(cfg: CanConfig) -> Msg:
    return Msg(
        "GATEWAY_STATUS",
        cfg.gateway.status_id,
        8,
        "GATEWAY",
        [],
        [
            Sig(
                "CRC",
                0,
                8,
                comment="AUTOSAR E2E profile 1 CRC (DATAID_BOTH): CRC-8 SAE J1850 polynomial 0x1D chained "
                "as the profile does (initial value 0x00, no final XOR) over Data ID low byte, Data ID high "
                "byte, bytes 1..7",
            ),
            Sig("Counter", 8, 4, minimum=0, maximum=14, comment="E2E profile 1 counter 0..14 (15 invalid)"),
            Sig("Mode", 16, 8, minimum=0, maximum=5, comment="gateway mode", choices=MODES),
            Sig("Gamma", 24, 8, minimum=0, maximum=1, comment="event trigger Gamma(t), paper eq 9"),
            Sig("Behaviour", 32, 8, comment="active behaviour alpha_i, paper eqs 10-11", choices=BEHAVIOURS),
            Sig("SolveTime", 40, 16, scale=0.1, unit="ms", comment="MPC solve wall time of the cycle"),
            Sig("SolverOk", 56, 1, comment="0: command is the shifted previous solution (fallback)"),
        ],
        "Gateway status, once per control period, protected by AUTOSAR E2E profile 1 (E2E_P01_DATAID_BOTH, "
        f"Data ID 0x{cfg.gateway.status_data_id:04X}, CRC byte 0, counter low nibble of byte 1).",
        round(cfg.control_period_s * 1000),
        attributes={
            "E2E_Profile": "P01",
            "E2E_DataIDMode": "BOTH",
            "E2E_DataID": cfg.gateway.status_data_id,
            "E2E_CRCOffsetBits": 0,
            "E2E_CounterOffsetBits": 8,
        },
    )


def ins_payload_msg(cfg: CanConfig) -> list[Sig]:
    """The signals of the 34-byte INSPVACMP payload."""
    deg39 = 180.0 / 2**39
    return [
        Sig(
            "MessageTime",
            0,
            32,
            scale=0.001,
            minimum=0,
            maximum=604800,
            unit="s",
            comment="seconds from GPS week start",
        ),
        Sig(
            "INSStatus",
            32,
            8,
            comment="NovAtel Inertial Solution Status (3 = INS_SOLUTION_GOOD)",
            choices=INS_STATUS_NAMES,
        ),
        Sig("PositionType", 40, 8, comment="NovAtel Position or Velocity Type", choices=POSITION_TYPE_NAMES),
        Sig(
            "Latitude",
            48,
            40,
            True,
            scale=deg39,
            minimum=-90,
            maximum=90,
            unit="deg",
            comment="WGS84 latitude, 5-byte, 180/2^39 deg",
        ),
        Sig(
            "Longitude",
            88,
            40,
            True,
            scale=deg39,
            minimum=-180,
            maximum=180,
            unit="deg",
            comment="WGS84 longitude, 5-byte, 180/2^39 deg",
        ),
        Sig("Height", 128, 32, True, scale=0.0001, unit="m", comment="ellipsoidal height (WGS84)"),
        Sig("NorthVelocity", 160, 16, True, scale=0.002, unit="m/s", comment="velocity north"),
        Sig("EastVelocity", 176, 16, True, scale=0.002, unit="m/s", comment="velocity east"),
        Sig("UpVelocity", 192, 16, True, scale=0.002, unit="m/s", comment="velocity up"),
        Sig(
            "Roll",
            208,
            16,
            True,
            scale=0.01,
            minimum=-180,
            maximum=180,
            unit="deg",
            comment="right-handed rotation from local level around y",
        ),
        Sig(
            "Pitch",
            224,
            16,
            True,
            scale=0.01,
            minimum=-90,
            maximum=90,
            unit="deg",
            comment="right-handed rotation from local level around x",
        ),
        Sig(
            "Azimuth",
            240,
            16,
            scale=0.01,
            minimum=0,
            maximum=360,
            unit="deg",
            comment="left-handed rotation around z, clockwise from north",
        ),
        Sig("AzimuthRate", 256, 16, True, scale=0.01, unit="deg/s", comment="rate of change of azimuth"),
    ]


def ins_messages(cfg: CanConfig) -> list[Msg]:
    s = cfg.ins
    inspvacmp_id = j1939_id(s.inspvacmp_priority, s.inspvacmp_pgn, s.source_address)
    return [
        inspvacmp_pieces(cfg, inspvacmp_id),
        Msg(
            "GNSS_POSITION_RAPID",
            j1939_id(s.position_priority, 129025, s.source_address),
            8,
            "INS",
            ["GATEWAY"],
            [
                Sig("Latitude", 0, 32, True, scale=1e-7, minimum=-90, maximum=90, unit="deg"),
                Sig("Longitude", 32, 32, True, scale=1e-7, minimum=-180, maximum=180, unit="deg"),
            ],
            f"Position rapid update. Source: {SRC_129025}.",
            round(1000 / s.rapid_rate_hz),
            extended=True,
        ),
        Msg(
            "GNSS_COG_SOG_RAPID",
            j1939_id(s.cog_sog_priority, 129026, s.source_address),
            8,
            "INS",
            ["GATEWAY"],
            [
                Sig("SID", 0, 8, comment="sequence id"),
                Sig("COGReference", 8, 2, comment="0 true, 1 magnetic", choices=COG_REFERENCE),
                Sig(
                    "COG",
                    16,
                    16,
                    scale=0.0001,
                    minimum=0,
                    maximum=6.2832,
                    unit="rad",
                    comment="course over ground",
                ),
                Sig(
                    "SOG",
                    32,
                    16,
                    scale=0.01,
                    minimum=0,
                    maximum=655.32,
                    unit="m/s",
                    comment="speed over ground",
                ),
            ],
            f"COG and SOG rapid update. Source: {SRC_129026}.",
            round(1000 / s.rapid_rate_hz),
            extended=True,
        ),
    ]


INSPVACMP_LENGTH = 34


def inspvacmp_pieces(cfg: CanConfig, frame_id: int) -> Msg:
    """The 8-byte NMEA 2000 fast-packet frames of INSPVACMP as they are on the wire, multiplexed by the
    frame index (byte 0 bits 0-4); their payload bytes reassemble into INSPVACMP
    (drive_bus_reassembled.dbc)."""
    n = frame_count(INSPVACMP_LENGTH)
    sigs = [
        Sig("FrameIndex", 0, 5, mux="M", comment="fast-packet frame index (0 = first frame)"),
        Sig(
            "SequenceCounter",
            5,
            3,
            comment="fast-packet sequence counter, the same in every frame of one message",
        ),
        Sig("TotalLength", 8, 8, mux="m0", comment="payload length of the whole message, bytes (34)"),
        Sig(
            "PayloadBytes0_5",
            16,
            8 * FIRST_FRAME_BYTES,
            mux="m0",
            comment="INSPVACMP payload bytes 0-5 (little endian as a 48-bit number)",
        ),
    ]
    for k in range(1, n):
        lo = FIRST_FRAME_BYTES + (k - 1) * NEXT_FRAME_BYTES
        hi = min(lo + NEXT_FRAME_BYTES, INSPVACMP_LENGTH) - 1
        sigs.append(
            Sig(
                f"PayloadBytes{lo}_{hi}",
                8,
                8 * (hi - lo + 1),
                mux=f"m{k}",
                comment=f"INSPVACMP payload bytes {lo}-{hi}",
            )
        )
    return Msg(
        "INSPVACMP_FP",
        frame_id,
        8,
        "INS",
        ["GATEWAY"],
        sigs,
        f"INSPVACMP as NMEA 2000 fast-packet frames ({n} frames of 8 bytes, unused bytes 0xFF): reassemble "
        "the payload bytes by frame index and decode them with INSPVACMP of drive_bus_reassembled.dbc. "
        f"Source: {SRC_INSPVACMP}.",
        round(1000 / cfg.ins.inspvacmp_rate_hz),
        extended=True,
        attributes={"NmeaFastPacket": 1, "FastPacketPayload": "INSPVACMP"},
    )


def inspvacmp_payload(cfg: CanConfig) -> Msg:
    """INSPVACMP after fast-packet reassembly: one 34-byte J1939 parameter group (the id of its pieces)."""
    s = cfg.ins
    msg = ins_payload_msg(cfg)
    return Msg(
        "INSPVACMP",
        j1939_id(s.inspvacmp_priority, s.inspvacmp_pgn, s.source_address),
        INSPVACMP_LENGTH,
        "INS",
        ["GATEWAY"],
        msg,
        "INSPVACMP, compact INS position/velocity/attitude: the 34-byte payload of the NMEA 2000 fast packet "
        "after reassembly (on the wire: INSPVACMP_FP of drive_bus.dbc). "
        f"Source: {SRC_INSPVACMP}.",
        round(1000 / s.inspvacmp_rate_hz),
        extended=True,
        frame_format="J1939PG",
        attributes={"NmeaFastPacket": 1, "FastPacketPieces": "INSPVACMP_FP"},
    )


# VFrameFormat as Vector's DBC files define it (index = value)
VFRAME_FORMATS = (
    "StandardCAN",
    "ExtendedCAN",
    "reserved",
    "J1939PG",
    "reserved",
    "reserved",
    "reserved",
    "reserved",
    "reserved",
    "reserved",
    "reserved",
    "reserved",
    "reserved",
    "reserved",
    "StandardCAN_FD",
    "ExtendedCAN_FD",
)
# further message attributes: name -> (DBC type definition, default)
MSG_ATTRIBUTES: dict[str, tuple[str, str | int]] = {
    "E2E_Profile": ("STRING", ""),
    "E2E_DataIDMode": ("STRING", ""),
    "E2E_DataID": ("INT 0 65535", 0),
    "E2E_CRCOffsetBits": ("INT 0 63", 0),
    "E2E_CounterOffsetBits": ("INT 0 63", 0),
    "NmeaFastPacket": ("INT 0 1", 0),
    "FastPacketPayload": ("STRING", ""),
    "FastPacketPieces": ("STRING", ""),
}


def _attr(value: str | int) -> str:
    return f'"{value}"' if isinstance(value, str) else str(value)


def render(msgs: list[Msg], nodes: list[str], title: str) -> str:
    out = [
        'VERSION ""',
        "",
        "NS_ :",
        "    NS_DESC_",
        "    CM_",
        "    BA_DEF_",
        "    BA_",
        "    VAL_",
        "    BA_DEF_DEF_",
        "",
        "BS_:",
        "",
        "BU_: " + " ".join(nodes),
        "",
    ]
    for m in msgs:
        fid = m.frame_id | 0x80000000 if m.extended else m.frame_id
        out.append(f"BO_ {fid} {m.name}: {m.length} {m.sender}")
        rx = ",".join(m.receivers) or "Vector__XXX"
        for s in m.signals:
            lo, hi = s.limits()
            sign = "-" if s.signed else "+"
            mux = f" {s.mux}" if s.mux else ""
            out.append(
                f" SG_ {s.name}{mux} : {s.start}|{s.bits}@1{sign} ({_num(s.scale)},{_num(s.offset)}) "
                f'[{_num(lo)}|{_num(hi)}] "{s.unit}" {rx}'
            )
        out.append("")
    out.append(f'CM_ "{title} Generated by scripts/gen_dbc.py; see docs/can-interface.md.";')
    for m in msgs:
        fid = m.frame_id | 0x80000000 if m.extended else m.frame_id
        out.append(f'CM_ BO_ {fid} "{m.comment}";')
        for s in m.signals:
            if s.comment:
                out.append(f'CM_ SG_ {fid} {s.name} "{s.comment}";')
    used = [a for a in MSG_ATTRIBUTES if any(a in m.attributes for m in msgs)]
    out.append('BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;')
    out.append('BA_DEF_ BO_ "VFrameFormat" ENUM ' + ",".join(f'"{f}"' for f in VFRAME_FORMATS) + ";")
    for a in used:
        out.append(f'BA_DEF_ BO_ "{a}" {MSG_ATTRIBUTES[a][0]};')
    out.append('BA_DEF_DEF_ "GenMsgCycleTime" 0;')
    out.append('BA_DEF_DEF_ "VFrameFormat" "StandardCAN";')
    for a in used:
        out.append(f'BA_DEF_DEF_ "{a}" {_attr(MSG_ATTRIBUTES[a][1])};')
    for m in msgs:
        fid = m.frame_id | 0x80000000 if m.extended else m.frame_id
        if m.cycle_ms:
            out.append(f'BA_ "GenMsgCycleTime" BO_ {fid} {m.cycle_ms};')
        fmt = m.frame_format or ("ExtendedCAN" if m.extended else "")
        if fmt:
            out.append(f'BA_ "VFrameFormat" BO_ {fid} {VFRAME_FORMATS.index(fmt)};')
        for a, v in m.attributes.items():
            out.append(f'BA_ "{a}" BO_ {fid} {_attr(v)};')
    for m in msgs:
        fid = m.frame_id | 0x80000000 if m.extended else m.frame_id
        for s in m.signals:
            if s.choices:
                vals = " ".join(f'{k} "{v}"' for k, v in s.choices.items())
                out.append(f"VAL_ {fid} {s.name} {vals} ;")
    return "\n".join(out) + "\n"


def build(cfg: CanConfig) -> dict[str, str]:
    """File name -> DBC text for the configuration."""
    drive = canopen_common(cfg) + [gateway_status(cfg)]
    drive_nodes = ["GATEWAY"]
    for i, node in enumerate(cfg.drives.nodes, start=1):
        drive += canopen_device(f"DRIVE{i}", node, "drive", cfg, ["GATEWAY"])
        drive_nodes.append(f"DRIVE{i}")
    drive += ins_messages(cfg)
    drive_nodes.append("INS")
    leg = canopen_common(cfg)
    leg_nodes = ["GATEWAY"]
    for li, legs in enumerate(cfg.cylinders.nodes, start=1):
        for ci, node in enumerate(legs, start=1):
            name = f"LEG{li}_CYL{ci}"
            leg += canopen_device(name, node, "cylinder", cfg, ["GATEWAY"])
            leg_nodes.append(name)
    return {
        "drive_bus.dbc": render(
            drive, drive_nodes, "BITNAZA drive bus (can0): drives W1..W4, SPAN INS, gateway."
        ),
        "drive_bus_reassembled.dbc": render(
            [inspvacmp_payload(cfg)],
            ["GATEWAY", "INS"],
            "BITNAZA drive bus (can0): NMEA 2000 fast-packet payloads after reassembly (INSPVACMP).",
        ),
        "leg_bus.dbc": render(leg, leg_nodes, "BITNAZA leg bus (can1): 24 electric cylinders."),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="gateway.toml with a [can] table (default: shipped)")
    ap.add_argument("--out", default=str(ROOT / "dbc"), help="output folder (default: dbc/)")
    args = ap.parse_args(argv)
    cfg = load_can_config(args.config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, text in build(cfg).items():
        (out / name).write_text(text)
        print(f"wrote {out / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
