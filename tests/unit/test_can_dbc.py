"""The DBC files: generated from the default config, read by `cantools dump`, usable by `cantools decode`."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from hil_gateway.can.codec import Codec
from hil_gateway.can.config import CanConfig

ROOT = Path(__file__).resolve().parents[2]
DBC = ROOT / "dbc"
CANTOOLS = str(Path(sys.executable).parent / "cantools")


def _gen_dbc():
    spec = importlib.util.spec_from_file_location("gen_dbc", ROOT / "scripts" / "gen_dbc.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["gen_dbc"] = mod  # dataclasses look their module up in sys.modules
    spec.loader.exec_module(mod)
    return mod


def test_committed_dbc_files_are_the_generator_output() -> None:
    for name, text in _gen_dbc().build(CanConfig()).items():
        assert (DBC / name).read_text() == text, f"dbc/{name} is stale: run scripts/gen_dbc.py"


@pytest.mark.parametrize("name", ["drive_bus.dbc", "drive_bus_reassembled.dbc", "leg_bus.dbc"])
def test_cantools_dump_reads_every_dbc(name: str) -> None:
    run = subprocess.run([CANTOOLS, "dump", str(DBC / name)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert "Name:" in run.stdout


def test_sources_are_cited_in_comments() -> None:
    text = (DBC / "drive_bus.dbc").read_text()
    assert "docs.novatel.com/OEM7/Content/SPAN_Logs/INSPVACMP.htm" in text
    assert "PGNCONFIG" in text and "129025" in text and "canboat" in text and "CiA 402" in text


def _decode(dbc: str, log: str) -> str:
    run = subprocess.run(
        [CANTOOLS, "decode", str(DBC / dbc)], input=log, capture_output=True, text=True, timeout=60
    )
    assert run.returncode == 0, run.stderr
    return run.stdout


def test_cantools_decode_cli_decodes_candump_lines() -> None:
    codec = Codec(CanConfig())
    cmd = codec.encode_drive_command(2, 0x000F, 2.5)  # 500 per mille of 5 N m
    status = codec.encode_cylinder_status(0x23, 0x1237, 0.0421)
    gnss = codec.encode_gnss_position(39.97, 116.316)
    # cantools locks onto the format of the first line: one run per candump format
    log_format = f"(1700000000.000000) can0 {cmd.arbitration_id:03X}#{bytes(cmd.data).hex().upper()}\n"
    default_format = f"  can0  {gnss.arbitration_id:08X}   [8]  " + " ".join(f"{b:02X}" for b in gnss.data)
    out = _decode("drive_bus.dbc", log_format)  # candump -L
    assert "DRIVE2_RPDO1" in out and "TargetTorque: 500 permille" in out
    # controlword 0x000F: the CiA 402 bits by name, with their value tables
    for bit in ("CW_SwitchOn: switch_on", "CW_EnableVoltage: enable_voltage", "CW_QuickStop: no_quick_stop"):
        assert bit in out, out
    assert "CW_EnableOperation: enable_operation" in out and "CW_FaultReset: no" in out
    out = _decode("drive_bus.dbc", default_format + "\n")  # candump default format, 29-bit id
    assert "GNSS_POSITION_RAPID" in out and "Latitude: 39.97 deg" in out
    line_leg = f"(1700000000.020000) can1 {status.arbitration_id:03X}#{bytes(status.data).hex().upper()}\n"
    out = _decode("leg_bus.dbc", line_leg)
    assert "LEG2_CYL3_TPDO1" in out and "PositionActual: 42100 inc" in out
    # statusword 0x1237: operation enabled, voltage enabled, quick stop not active, remote, mode bit 12
    for bit in (
        "SW_OperationEnabled: operation_enabled",
        "SW_Fault: no_fault",
        "SW_QuickStop: quick_stop_not_active",
        "SW_Remote: remote",
        "SW_TargetReached: no",
        "SW_OperationModeSpecific: 1",
    ):
        assert bit in out, out


def test_word_bits_come_from_the_cia402_definition() -> None:
    """The DBC bit signals of statusword/controlword are hil_gateway.can.cia402's fields, value tables too."""
    from hil_gateway.can import cia402

    db = cantools.database.load_file(DBC / "drive_bus.dbc")
    for msg, prefix, fields in (
        ("DRIVE1_TPDO1", "SW", cia402.STATUSWORD_FIELDS),
        ("DRIVE1_RPDO1", "CW", cia402.CONTROLWORD_FIELDS),
    ):
        m = db.get_message_by_name(msg)
        for f in fields:
            sig = m.get_signal_by_name(f"{prefix}_{f.name}")
            assert (sig.start, sig.length) == (f.bit, f.length)
            assert {int(k): str(v) for k, v in (sig.choices or {}).items()} == f.choices
    sw = db.get_message_by_name("DRIVE1_TPDO1")
    state_bits = {s.name: s.start for s in sw.signals if s.start in (0, 1, 2, 3, 5, 6)}
    assert state_bits["SW_Fault"] == cia402.Statusword.FAULT.bit_length() - 1
    # the codec still sees one word: the state of a decoded statusword is the CiA 402 state
    codec = Codec(CanConfig())
    d = codec.decode(codec.encode_drive_status(1, 0x0627, 0.0), "drive")
    assert cia402.state_from_statusword(d.signals["statusword"]) == cia402.Cia402State.OPERATION_ENABLED
    emcy = db.get_message_by_name("DRIVE1_EMCY").get_signal_by_name("ErrorCode")
    assert str(emcy.choices[cia402.EmcyCode.RPDO_TIMEOUT]) == "rpdo_timeout"
    assert str(emcy.choices[cia402.EmcyCode.CONTINUOUS_OVER_CURRENT]) == "continuous_over_current"


def test_dbc_files_load_in_canmatrix_with_value_tables_and_multiplexing() -> None:
    import canmatrix.formats

    from hil_gateway.can.novatel import INS_STATUS_NAMES, POSITION_TYPE_NAMES

    drive = canmatrix.formats.loadp_flat(str(DBC / "drive_bus.dbc"))
    leg = canmatrix.formats.loadp_flat(str(DBC / "leg_bus.dbc"))
    payload = canmatrix.formats.loadp_flat(str(DBC / "drive_bus_reassembled.dbc"))
    sw = leg.frame_by_name("LEG3_CYL2_TPDO1").signal_by_name("SW_QuickStop")
    assert sw.values == {0: "quick_stop_active", 1: "quick_stop_not_active"}
    emcy = drive.frame_by_name("DRIVE2_EMCY").signal_by_name("ErrorCode")
    assert emcy.values[0x8250] == "rpdo_timeout"
    pieces = drive.frame_by_name("INSPVACMP_FP")
    assert pieces.is_multiplexed and pieces.size == 8 and pieces.arbitration_id.extended
    ins = payload.frame_by_name("INSPVACMP")
    assert ins.size == 34 and ins.is_j1939 and ins.attributes["FastPacketPieces"] == "INSPVACMP_FP"
    assert ins.signal_by_name("INSStatus").values == INS_STATUS_NAMES
    assert ins.signal_by_name("PositionType").values == POSITION_TYPE_NAMES
    status = drive.frame_by_name("GATEWAY_STATUS")
    assert status.attributes["E2E_Profile"] == "P01" and int(status.attributes["E2E_DataID"]) == 0x0120


def test_inspvacmp_pieces_decode_in_cantools_and_reassemble_into_the_payload_message() -> None:
    """A tool that decodes the wire frames (cantools, drive_bus.dbc) gets every 8-byte piece without an
    error; reassembling their payload bytes by frame index gives the 34 bytes that INSPVACMP of
    drive_bus_reassembled.dbc decodes to the values sent."""
    codec = Codec(CanConfig())
    pva = dict(
        gps_week_time_s=345600.25,
        latitude_deg=39.97,
        longitude_deg=116.316,
        height_m=48.3,
        vel_north_mps=0.8,
        vel_east_mps=-0.25,
        vel_up_mps=0.0,
        roll_rad=0.002,
        pitch_rad=-0.001,
        azimuth_rad=1.2,
        azimuth_rate_radps=0.05,
        ins_status=3,
        position_type=56,
    )
    pieces = codec.encode_ins_pva(**pva)
    wire = cantools.database.load_file(DBC / "drive_bus.dbc")
    payload_db = cantools.database.load_file(DBC / "drive_bus_reassembled.dbc")
    log = "".join(
        f"(1700000000.{k:06d}) can0 {m.arbitration_id:08X}#{bytes(m.data).hex().upper()}\n"
        for k, m in enumerate(pieces)
    )
    out = _decode("drive_bus.dbc", log)
    assert out.count("INSPVACMP_FP(") == len(pieces) and "wrong" not in out.lower(), out
    parts: dict[int, bytes] = {}
    length = None
    for m in pieces:
        dec = wire.decode_message(m.arbitration_id, bytes(m.data))
        k = dec["FrameIndex"]
        if k == 0:
            length = dec["TotalLength"]
        for name, value in dec.items():
            if name.startswith("PayloadBytes"):
                lo, hi = (int(x) for x in name.removeprefix("PayloadBytes").split("_"))
                parts[lo] = int(value).to_bytes(hi - lo + 1, "little")
    data = b"".join(parts[k] for k in sorted(parts))
    assert length == 34 and len(data) == 34
    sig = payload_db.get_message_by_name("INSPVACMP").decode(data)
    assert sig["INSStatus"] == "INS_SOLUTION_GOOD" and sig["PositionType"] == "INS_RTKFIXED"
    assert abs(sig["Latitude"] - 39.97) < 1e-9 and abs(sig["Longitude"] - 116.316) < 1e-9
    assert abs(sig["MessageTime"] - 345600.25) < 1e-3 and abs(sig["EastVelocity"] + 0.25) < 1e-3
    # and the codec, which reassembles itself, gives the same
    d = [x for x in (codec.decode(m, "drive") for m in pieces) if x is not None]
    assert len(d) == 1 and d[0].kind == "ins_pva" and abs(d[0].signals["latitude_deg"] - 39.97) < 1e-9
