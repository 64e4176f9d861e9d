"""The EDS files in eds/: standard (the ``canopen`` package imports them), and consistent with the DBC files
and hil_gateway.can.cia402 (PDO COB-IDs, mapping entries = the DBC frame layouts)."""

import subprocess
import sys

import canopen
import pytest

from hil_gateway.can.cia402 import OdIndex, rpdo_id, tpdo_id
from hil_gateway.can.codec import load_dbc_messages
from hil_gateway.can.config import CanConfig
from hil_gateway.can.eds import (
    CYLINDER_EDS,
    CYLINDER_IDENTITY,
    CYLINDER_PDOS,
    DRIVE_EDS,
    DRIVE_IDENTITY,
    DRIVE_PDOS,
    eds_dir,
    read_eds,
)

DBC = load_dbc_messages()
CFG = CanConfig()
# (EDS file, identity, PDOs, DBC message name prefix of each node, node ids)
KINDS = [
    (DRIVE_EDS, DRIVE_IDENTITY, DRIVE_PDOS, [(f"DRIVE{w + 1}", n) for w, n in enumerate(CFG.drives.nodes)]),
    (
        CYLINDER_EDS,
        CYLINDER_IDENTITY,
        CYLINDER_PDOS,
        [
            (f"LEG{li + 1}_CYL{ci + 1}", n)
            for li, leg in enumerate(CFG.cylinders.nodes)
            for ci, n in enumerate(leg)
        ],
    ),
]
# DBC value signals of the PDO frames: object -> DBC signal name (the word objects are bit signals)
VALUE_SIGNAL = {
    OdIndex.TARGET_TORQUE: "TargetTorque",
    OdIndex.TORQUE_ACTUAL: "TorqueActual",
    OdIndex.VELOCITY_ACTUAL: "VelocityActual",
    OdIndex.POSITION_ACTUAL: "PositionActual",
    OdIndex.TARGET_POSITION: "TargetPosition",
}
WORD_PREFIX = {OdIndex.CONTROLWORD: "CW_", OdIndex.STATUSWORD: "SW_"}


def _mapping(od, map_index):
    return [od[map_index][s].default for s in range(1, od[map_index][0].default + 1)]


@pytest.mark.parametrize(("file", "ident", "pdos", "nodes"), KINDS, ids=["drive", "cylinder"])
def test_canopen_imports_the_eds_and_it_matches_the_dbc(file, ident, pdos, nodes):
    for prefix, node in nodes:
        od = canopen.objectdictionary.import_od(str(eds_dir() / file), node)
        assert od[0x1018][1].default == ident.vendor_id
        assert od[0x1018][2].default == ident.product_code
        assert od[0x1018][3].default == ident.revision
        assert od[0x1017].default == round(CFG.drives.heartbeat_period_s * 1e3)
        assert od[0x6060].default == ident.default_mode == od[0x6061].default
        assert od[0x6502].default == ident.supported_modes
        assert od[0x1000].default & 0xFFFF == 402  # CiA 402 device profile
        for receive, layouts in ((True, pdos.rpdos), (False, pdos.tpdos)):
            com, mapping = (0x1400, 0x1600) if receive else (0x1800, 0x1A00)
            for p in layouts:
                kind = "RPDO" if receive else "TPDO"
                msg = DBC[f"{prefix}_{kind}{p.number}"]
                cob = od[com + p.number - 1][1].default
                assert cob == (rpdo_id if receive else tpdo_id)(node, p.number) == msg.frame_id
                entries = _mapping(od, mapping + p.number - 1)
                assert tuple(entries) == p.entries
                # the mapping is the DBC layout: each object at the DBC's bit position with its length
                bit = 0
                for e in entries:
                    index, size = e >> 16, e & 0xFF
                    assert od[index].pdo_mappable, hex(index)
                    assert len(od[index].encode_raw(0)) * 8 == size
                    if index in WORD_PREFIX:
                        words = [s for s in msg.signals if s.name.startswith(WORD_PREFIX[index])]
                        assert min(s.start for s in words) == bit
                        assert max(s.start + s.length for s in words) == bit + size
                    else:
                        sig = msg.get_signal_by_name(VALUE_SIGNAL[index])
                        assert (sig.start, sig.length, sig.is_signed) == (
                            bit,
                            size,
                            od[index].data_type in canopen.objectdictionary.SIGNED_TYPES,
                        )
                    bit += size
                assert bit == 8 * msg.length


@pytest.mark.parametrize("file", [DRIVE_EDS, CYLINDER_EDS])
def test_own_reader_agrees_with_canopen(file):
    path = eds_dir() / file
    ref = canopen.objectdictionary.import_od(str(path), 7)
    od = read_eds(path, 7)
    ref_vars = {}
    for obj in ref.values():
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            ref_vars[(obj.index, 0)] = obj
        else:
            ref_vars.update({(obj.index, v.subindex): v for v in obj.values()})
    assert set(ref_vars) == set(od.entries)
    for key, var in ref_vars.items():
        e = od.entries[key]
        assert e.default == var.default, key
        assert e.access == var.access_type, key
        assert e.pdo_mappable == var.pdo_mappable, key
        if not e.data_type.string:
            assert e.data_type.size == len(var.encode_raw(0)), key


def test_committed_eds_is_the_generators_output(tmp_path):
    root = eds_dir().parent
    subprocess.run([sys.executable, str(root / "scripts" / "gen_eds.py"), "--out", str(tmp_path)], check=True)
    for file in (DRIVE_EDS, CYLINDER_EDS):
        assert (tmp_path / file).read_text() == (eds_dir() / file).read_text(), file
