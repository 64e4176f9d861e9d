#!/usr/bin/env python3
"""Generate eds/wheel_drive.eds and eds/cylinder.eds (CiA 306 electronic data sheets).

Usage: ``python scripts/gen_eds.py [--out eds/]``. The committed EDS files are this script's output; the
PDO COB-IDs and mappings are the ones of the DBC files and ``hil_gateway.can.cia402`` (checked by
tests/unit/test_eds_files.py). Object values that depend on the node id use ``$NODEID`` (CiA 306).
The object dictionary the emulator's SDO server answers from is read from these files.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil_gateway.can.cia402 import COB_RPDO, COB_TPDO  # noqa: E402
from hil_gateway.can.eds import (  # noqa: E402
    CYLINDER_IDENTITY,
    CYLINDER_PDOS,
    DRIVE_IDENTITY,
    DRIVE_PDOS,
    DeviceIdentity,
    NodePdos,
    PdoLayout,
)

# CiA 306 data types
BOOLEAN, INTEGER8, INTEGER16, INTEGER32 = 0x0001, 0x0002, 0x0003, 0x0004
UNSIGNED8, UNSIGNED16, UNSIGNED32, VISIBLE_STRING = 0x0005, 0x0006, 0x0007, 0x0009
VAR, ARRAY, RECORD = 0x7, 0x8, 0x9
MAX_MAP_ENTRIES = 8  # mapping entries per PDO (8 x 8 bit fill a classic frame)


@dataclass(frozen=True)
class Var:
    name: str
    data_type: int
    access: str
    default: str
    pdo: bool = False
    low: str | None = None
    high: str | None = None


@dataclass(frozen=True)
class Obj:
    index: int
    name: str
    var: Var | None = None  # a VAR
    subs: tuple[Var, ...] = ()  # a RECORD / ARRAY: sub 0, 1, ...
    object_type: int = VAR


def _var_lines(v: Var) -> list[str]:
    lines = [
        f"ParameterName={v.name}",
        f"ObjectType=0x{VAR:X}",
        f"DataType=0x{v.data_type:04X}",
        f"AccessType={v.access}",
        f"DefaultValue={v.default}",
        f"PDOMapping={int(v.pdo)}",
    ]
    if v.low is not None:
        lines.append(f"LowLimit={v.low}")
    if v.high is not None:
        lines.append(f"HighLimit={v.high}")
    return lines


def _pdo_objects(pdos: tuple[PdoLayout, ...], receive: bool) -> list[Obj]:
    out: list[Obj] = []
    com_base, map_base = (0x1400, 0x1600) if receive else (0x1800, 0x1A00)
    cob_base = COB_RPDO if receive else COB_TPDO
    kind = "RPDO" if receive else "TPDO"
    for p in pdos:
        com = Obj(
            com_base + p.number - 1,
            f"{kind}{p.number} communication parameter",
            subs=(
                Var("Highest sub-index supported", UNSIGNED8, "ro", "2"),
                Var(
                    f"COB-ID used by {kind}{p.number}",
                    UNSIGNED32,
                    "rw",
                    f"$NODEID+0x{cob_base[p.number - 1]:X}",
                ),
                Var("Transmission type", UNSIGNED8, "rw", "1"),  # synchronous, every SYNC
            ),
            object_type=RECORD,
        )
        # RPDO mappings are fixed (the emulator decodes RPDOs with the DBC layout); TPDO mappings writable
        access = "ro" if receive else "rw"
        n = len(p.entries) if receive else MAX_MAP_ENTRIES
        entries = [f"0x{e:08X}" for e in p.entries] + ["0x00000000"] * (n - len(p.entries))
        mapping = Obj(
            map_base + p.number - 1,
            f"{kind}{p.number} mapping parameter",
            subs=(
                Var("Number of mapped objects", UNSIGNED8, access, str(len(p.entries)), low="0", high=str(n)),
                *(Var(f"Mapped object {i + 1}", UNSIGNED32, access, e) for i, e in enumerate(entries)),
            ),
            object_type=RECORD,
        )
        out += [com, mapping]
    return out


def _identity(ident: DeviceIdentity) -> Obj:
    return Obj(
        0x1018,
        "Identity object",
        subs=(
            Var("Highest sub-index supported", UNSIGNED8, "ro", "4"),
            Var("Vendor-ID", UNSIGNED32, "ro", f"0x{ident.vendor_id:08X}"),
            Var("Product code", UNSIGNED32, "ro", f"0x{ident.product_code:08X}"),
            Var("Revision number", UNSIGNED32, "ro", f"0x{ident.revision:08X}"),
            Var("Serial number", UNSIGNED32, "ro", "0x00000000"),  # per device: the emulator's node id
        ),
        object_type=RECORD,
    )


def _common(ident: DeviceIdentity, name: str) -> list[Obj]:
    return [
        Obj(0x1000, "Device type", Var("Device type", UNSIGNED32, "ro", "0x00020192")),  # CiA 402 servo
        Obj(0x1001, "Error register", Var("Error register", UNSIGNED8, "ro", "0")),
        Obj(
            0x1008, "Manufacturer device name", Var("Manufacturer device name", VISIBLE_STRING, "const", name)
        ),
        Obj(0x1017, "Producer heartbeat time", Var("Producer heartbeat time", UNSIGNED16, "rw", "100")),
        _identity(ident),
    ]


def _modes(default: int, supported: int) -> list[Obj]:
    return [
        Obj(0x6040, "Controlword", Var("Controlword", UNSIGNED16, "rw", "0", pdo=True)),
        Obj(0x6041, "Statusword", Var("Statusword", UNSIGNED16, "ro", "0", pdo=True)),
        Obj(
            0x6060,
            "Modes of operation",
            Var("Modes of operation", INTEGER8, "rw", str(default), low="0", high="10"),
        ),
        Obj(
            0x6061,
            "Modes of operation display",
            Var("Modes of operation display", INTEGER8, "ro", str(default)),
        ),
        Obj(
            0x6502,
            "Supported drive modes",
            Var("Supported drive modes", UNSIGNED32, "ro", f"0x{supported:08X}"),
        ),
    ]


def _device(ident: DeviceIdentity, pdos: NodePdos) -> list[Obj]:
    """What both node kinds have: the communication objects, their PDOs, the CiA 402 modes, 0x6064."""
    return [
        *_common(ident, ident.product_name),
        *_pdo_objects(pdos.rpdos, receive=True),
        *_pdo_objects(pdos.tpdos, receive=False),
        *_modes(ident.default_mode, ident.supported_modes),
        Obj(0x6064, "Position actual value", Var("Position actual value", INTEGER32, "ro", "0", pdo=True)),
    ]


def drive_objects() -> list[Obj]:
    """The wheel drive (CiA 402 servo, cyclic synchronous torque mode)."""
    return [
        *_device(DRIVE_IDENTITY, DRIVE_PDOS),
        Obj(0x606C, "Velocity actual value", Var("Velocity actual value", INTEGER32, "ro", "0", pdo=True)),
        Obj(
            0x6071,
            "Target torque",
            Var("Target torque", INTEGER16, "rw", "0", pdo=True, low="-3000", high="3000"),
        ),
        Obj(0x6076, "Motor rated torque", Var("Motor rated torque", UNSIGNED32, "ro", "5000")),  # mN m
        Obj(0x6077, "Torque actual value", Var("Torque actual value", INTEGER16, "ro", "0", pdo=True)),
    ]


def cylinder_objects() -> list[Obj]:
    """The electric cylinder (CiA 402, cyclic synchronous position mode)."""
    return [
        *_device(CYLINDER_IDENTITY, CYLINDER_PDOS),
        Obj(0x607A, "Target position", Var("Target position", INTEGER32, "rw", "0", pdo=True)),
    ]


def render(objects: list[Obj], ident: DeviceIdentity, file_name: str, description: str) -> str:
    """The EDS text of ``objects``."""
    n_rx = sum(1 for o in objects if 0x1400 <= o.index < 0x1600)
    n_tx = sum(1 for o in objects if 0x1800 <= o.index < 0x1A00)
    out = [
        "[FileInfo]",
        f"FileName={file_name}",
        "FileVersion=1",
        "FileRevision=0",
        "EDSVersion=4.0",
        f"Description={description}",
        "CreatedBy=scripts/gen_eds.py",
        "",
        "[DeviceInfo]",
        f"VendorName={ident.vendor_name}",
        f"VendorNumber=0x{ident.vendor_id:08X}",
        f"ProductName={ident.product_name}",
        f"ProductNumber=0x{ident.product_code:08X}",
        f"RevisionNumber=0x{ident.revision:08X}",
        *(f"BaudRate_{b}=1" for b in (125, 250, 500, 1000)),
        "SimpleBootUpMaster=0",
        "SimpleBootUpSlave=1",
        "Granularity=8",
        "DynamicChannelsSupported=0",
        "GroupMessaging=0",
        f"NrOfRXPDO={n_rx}",
        f"NrOfTXPDO={n_tx}",
        "LSS_Supported=0",
        "",
        "[DummyUsage]",
        *(f"Dummy{i:04X}=0" for i in range(1, 8)),
        "",
    ]
    mandatory = [o for o in objects if o.index in (0x1000, 0x1001, 0x1018)]
    optional = [o for o in objects if o not in mandatory]
    for title, group in (("MandatoryObjects", mandatory), ("OptionalObjects", optional)):
        out.append(f"[{title}]")
        out.append(f"SupportedObjects={len(group)}")
        out += [f"{i + 1}=0x{o.index:04X}" for i, o in enumerate(group)]
        out.append("")
    out += ["[ManufacturerObjects]", "SupportedObjects=0", ""]
    for o in sorted(objects, key=lambda o: o.index):
        out.append(f"[{o.index:04X}]")
        if o.var is not None:
            out += _var_lines(o.var)
            out.append("")
            continue
        out += [f"ParameterName={o.name}", f"ObjectType=0x{o.object_type:X}", f"SubNumber={len(o.subs)}", ""]
        for sub, v in enumerate(o.subs):
            out.append(f"[{o.index:04X}sub{sub:X}]")
            out += _var_lines(v)
            out.append("")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "eds", help="output folder (default: eds/)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for file_name, objects, ident, text in (
        ("wheel_drive.eds", drive_objects(), DRIVE_IDENTITY, "BITNAZA wheel drive, CiA 402 torque (CST)"),
        (
            "cylinder.eds",
            cylinder_objects(),
            CYLINDER_IDENTITY,
            "BITNAZA leg cylinder, CiA 402 position (CSP)",
        ),
    ):
        (args.out / file_name).write_text(render(objects, ident, file_name, text), encoding="ascii")
        print(f"wrote {args.out / file_name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
