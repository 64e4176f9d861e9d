#!/usr/bin/env python3
"""Generate dbc/drive_bus.dbc and dbc/leg_bus.dbc from a CAN configuration (default: the shipped one).

Usage: ``python scripts/gen_dbc.py [--config gateway.toml] [--out dbc/]``. The committed DBC files are the
output for the default configuration; regenerate them only when node ids or the INS address/PGN change.
Layouts and their sources: docs/can-interface.md.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil_gateway.can.cia402 import (  # noqa: E402
    COB_NMT,
    COB_SYNC,
    NMT_COMMAND_NAMES,
    NMT_STATE_NAMES,
    emcy_id,
    heartbeat_id,
    rpdo_id,
    tpdo_id,
)
from hil_gateway.can.config import CanConfig, load_can_config  # noqa: E402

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

    def limits(self) -> tuple[float, float]:
        if self.signed:
            lo, hi = -(2 ** (self.bits - 1)), 2 ** (self.bits - 1) - 1
        else:
            lo, hi = 0, 2**self.bits - 1
        lo_p, hi_p = lo * self.scale + self.offset, hi * self.scale + self.offset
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


def _num(x: float) -> str:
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
            COB_NMT,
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
                    choices=NMT_COMMAND_NAMES,
                ),
                Sig("NodeId", 8, 8, minimum=0, maximum=127, comment="target node, 0 = all nodes"),
            ],
            f"NMT node control. Source: {SRC_CIA301}.",
        ),
        Msg(
            "SYNC",
            COB_SYNC,
            0,
            "GATEWAY",
            [],
            [],
            f"SYNC without counter, once per control period; synchronous PDOs follow. Source: {SRC_CIA301}.",
            period_ms,
        ),
    ]


def canopen_device(prefix: str, node: int, kind: str, cfg: CanConfig, receivers: list[str]) -> list[Msg]:
    period_ms = round(cfg.control_period_s * 1000)
    dev = prefix
    msgs: list[Msg] = []
    cw = Sig("Controlword", 0, 16, comment="0x6040 controlword")
    sw = Sig("Statusword", 0, 16, comment="0x6041 statusword")
    if kind == "drive":
        msgs.append(
            Msg(
                f"{prefix}_RPDO1",
                rpdo_id(node, 1),
                4,
                "GATEWAY",
                [dev],
                [
                    cw,
                    Sig(
                        "TargetTorque",
                        16,
                        16,
                        True,
                        minimum=-3000,
                        maximum=3000,
                        unit="permille",
                        comment="0x6071 target torque, per mille of rated torque 0x6076",
                    ),
                ],
                f"RPDO1, cyclic synchronous torque mode (0x6060 = 10). Source: {SRC_CIA402}.",
                period_ms,
            )
        )
        msgs.append(
            Msg(
                f"{prefix}_TPDO1",
                tpdo_id(node, 1),
                4,
                dev,
                receivers,
                [
                    sw,
                    Sig(
                        "TorqueActual",
                        16,
                        16,
                        True,
                        minimum=-3000,
                        maximum=3000,
                        unit="permille",
                        comment="0x6077 torque actual value, per mille of rated torque",
                    ),
                ],
                f"TPDO1, transmission type 1 (every SYNC). Source: {SRC_CIA402}.",
                period_ms,
            )
        )
        msgs.append(
            Msg(
                f"{prefix}_TPDO2",
                tpdo_id(node, 2),
                8,
                dev,
                receivers,
                [
                    Sig(
                        "VelocityActual",
                        0,
                        32,
                        True,
                        unit="inc/s",
                        comment="0x606C velocity actual value, motor encoder increments per second",
                    ),
                    Sig(
                        "PositionActual",
                        32,
                        32,
                        True,
                        unit="inc",
                        comment="0x6064 position actual value, motor encoder increments, wraps modulo 2^32",
                    ),
                ],
                f"TPDO2, transmission type 1 (every SYNC). Source: {SRC_CIA402}.",
                period_ms,
            )
        )
    else:
        msgs.append(
            Msg(
                f"{prefix}_RPDO1",
                rpdo_id(node, 1),
                6,
                "GATEWAY",
                [dev],
                [cw, Sig("TargetPosition", 16, 32, True, unit="inc", comment="0x607A target position")],
                f"RPDO1, cyclic synchronous position mode (0x6060 = 8). Source: {SRC_CIA402}.",
                period_ms,
            )
        )
        msgs.append(
            Msg(
                f"{prefix}_TPDO1",
                tpdo_id(node, 1),
                6,
                dev,
                receivers,
                [sw, Sig("PositionActual", 16, 32, True, unit="inc", comment="0x6064 position actual value")],
                f"TPDO1, transmission type 1 (every SYNC). Source: {SRC_CIA402}.",
                period_ms,
            )
        )
    hb_ms = round((cfg.drives if kind == "drive" else cfg.cylinders).heartbeat_period_s * 1000)
    msgs.append(
        Msg(
            f"{prefix}_EMCY",
            emcy_id(node),
            8,
            dev,
            receivers,
            [
                Sig("ErrorCode", 0, 16, comment="emergency error code (CiA 301 / CiA 402)"),
                Sig("ErrorRegister", 16, 8, comment="0x1001 error register"),
                Sig("ManufacturerError", 24, 40, comment="manufacturer specific error field"),
            ],
            f"EMCY, on event. Source: {SRC_CIA301}.",
        )
    )
    msgs.append(
        Msg(
            f"{prefix}_HEARTBEAT",
            heartbeat_id(node),
            1,
            dev,
            receivers,
            [Sig("NMTState", 0, 8, minimum=0, maximum=127, comment="NMT state", choices=NMT_STATE_NAMES)],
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
                comment="CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over Data ID low, "
                "Data ID high, bytes 1..7 (AUTOSAR E2E profile 1 layout, DATAID_BOTH)",
            ),
            Sig("Counter", 8, 4, minimum=0, maximum=14, comment="E2E alive counter 0..14"),
            Sig("Mode", 16, 8, minimum=0, maximum=5, comment="gateway mode", choices=MODES),
            Sig("Gamma", 24, 8, minimum=0, maximum=1, comment="event trigger Gamma(t), paper eq 9"),
            Sig("Behaviour", 32, 8, comment="active behaviour alpha_i, paper eqs 10-11", choices=BEHAVIOURS),
            Sig("SolveTime", 40, 16, scale=0.1, unit="ms", comment="MPC solve wall time of the cycle"),
            Sig("SolverOk", 56, 1, comment="0: command is the shifted previous solution (fallback)"),
        ],
        "Gateway status, once per control period, E2E protected (counter + CRC).",
        round(cfg.control_period_s * 1000),
    )


def ins_messages(cfg: CanConfig) -> list[Msg]:
    s = cfg.ins
    deg39 = 180.0 / 2**39
    ins = [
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
        Sig("INSStatus", 32, 8, comment="NovAtel Inertial Solution Status (3 = INS_SOLUTION_GOOD)"),
        Sig("PositionType", 40, 8, comment="NovAtel Position or Velocity Type"),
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
    return [
        Msg(
            "INSPVACMP",
            j1939_id(s.inspvacmp_priority, s.inspvacmp_pgn, s.source_address),
            34,
            "INS",
            ["GATEWAY"],
            ins,
            f"INSPVACMP, compact INS position/velocity/attitude. Source: {SRC_INSPVACMP}.",
            round(1000 / s.inspvacmp_rate_hz),
            extended=True,
        ),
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
            out.append(
                f" SG_ {s.name} : {s.start}|{s.bits}@1{sign} ({_num(s.scale)},{_num(s.offset)}) "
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
    out.append('BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;')
    out.append('BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN";')
    out.append('BA_DEF_DEF_ "GenMsgCycleTime" 0;')
    out.append('BA_DEF_DEF_ "VFrameFormat" "StandardCAN";')
    for m in msgs:
        fid = m.frame_id | 0x80000000 if m.extended else m.frame_id
        if m.cycle_ms:
            out.append(f'BA_ "GenMsgCycleTime" BO_ {fid} {m.cycle_ms};')
        if m.extended:
            out.append(f'BA_ "VFrameFormat" BO_ {fid} 1;')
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
