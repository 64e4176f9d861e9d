"""Codec: encode -> decode round trips within half a scaling step, bad frames counted and never raised."""

from __future__ import annotations

import dataclasses
import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil_gateway.can.codec import Codec
from hil_gateway.can.config import CanConfig, CylindersConfig, DrivesConfig

CFG = CanConfig()
CODEC = Codec(CFG)  # shared for the stateless round trips (status/fast-packet tests make their own)
D = CFG.drives
TORQUE_STEP = D.rated_torque_nm / 1000.0
ANGLE_STEP = 2 * math.pi / (D.gear_ratio * D.encoder_increments_per_rev)
CYL_STEP = 1.0 / CFG.cylinders.increments_per_m
LATLON_STEP = 180.0 / 2**39
finite = {"allow_nan": False, "allow_infinity": False}


def _one(codec: Codec, msg: can.Message, bus: str):
    out = codec.decode(msg, bus)
    assert out is not None, dict(codec.errors)
    return out


@given(st.sampled_from(D.nodes), st.integers(0, 0xFFFF), st.floats(-15.0, 15.0, **finite))
def test_drive_command_roundtrip(node: int, cw: int, torque: float) -> None:
    d = _one(CODEC, CODEC.encode_drive_command(node, cw, torque), "drive")
    assert d.kind == "drive_command" and d.node == node and d.device == f"drive{D.nodes.index(node) + 1}"
    assert d.signals["controlword"] == cw
    assert abs(d.signals["torque_nm"] - torque) <= TORQUE_STEP / 2 + 1e-12


@given(st.sampled_from(D.nodes), st.integers(0, 0xFFFF), st.floats(-15.0, 15.0, **finite))
def test_drive_status_roundtrip(node: int, sw: int, torque: float) -> None:
    d = _one(CODEC, CODEC.encode_drive_status(node, sw, torque), "drive")
    assert d.kind == "drive_status" and d.signals["statusword"] == sw
    assert abs(d.signals["torque_nm"] - torque) <= TORQUE_STEP / 2 + 1e-12


@given(st.sampled_from(D.nodes), st.floats(-300.0, 300.0, **finite), st.floats(-3000.0, 3000.0, **finite))
def test_drive_motion_roundtrip(node: int, speed: float, angle: float) -> None:
    d = _one(CODEC, CODEC.encode_drive_motion(node, speed, angle), "drive")
    assert d.kind == "drive_motion"
    assert abs(d.signals["wheel_speed_radps"] - speed) <= ANGLE_STEP / 2 + 1e-12
    assert abs(d.signals["wheel_angle_rad"] - angle) <= ANGLE_STEP / 2 + 1e-9
    assert d.signals["motor_speed_radps"] == pytest.approx(d.signals["wheel_speed_radps"] * D.gear_ratio)


def test_wheel_angle_wraps_like_an_int32_encoder_counter() -> None:
    span = 2**32 * ANGLE_STEP  # one full counter revolution, rad at the wheel
    angle = 0.75 * span  # beyond +2^31 increments
    d = _one(CODEC, CODEC.encode_drive_motion(1, 0.0, angle), "drive")
    assert d.signals["wheel_angle_rad"] == pytest.approx(angle - span, abs=ANGLE_STEP)


def test_rpm_velocity_unit() -> None:
    cfg = dataclasses.replace(CFG, drives=dataclasses.replace(D, velocity_unit="rpm"))
    codec = Codec(cfg)
    msg = codec.encode_drive_motion(1, 10.0, 0.0)  # 10 rad/s wheel = 400 rad/s motor = 3819.7 rpm
    assert int.from_bytes(msg.data[0:4], "little", signed=True) == round(400 * 60 / (2 * math.pi))
    d = _one(codec, msg, "drive")
    assert abs(d.signals["wheel_speed_radps"] - 10.0) <= 2 * math.pi / 60 / D.gear_ratio / 2


@given(st.integers(1, 4), st.integers(1, 6), st.integers(0, 0xFFFF), st.floats(-2.0, 2.0, **finite))
def test_cylinder_roundtrips(leg: int, cyl: int, word: int, pos: float) -> None:
    node = CODEC.cylinder_node(leg, cyl)
    for enc, kind in (
        (CODEC.encode_cylinder_command, "cylinder_command"),
        (CODEC.encode_cylinder_status, "cylinder_status"),
    ):
        d = _one(CODEC, enc(node, word, pos), "leg")
        assert d.kind == kind and d.device == f"leg{leg}.cyl{cyl}" and d.index == (leg, cyl)
        assert abs(d.signals["position_m"] - pos) <= CYL_STEP / 2 + 1e-12


ins_values = st.fixed_dictionaries(
    {
        "gps_week_time_s": st.floats(0, 604800, **finite),
        "latitude_deg": st.floats(-90, 90, **finite),
        "longitude_deg": st.floats(-180, 180, **finite),
        "height_m": st.floats(-1000, 9000, **finite),
        "vel_north_mps": st.floats(-60, 60, **finite),
        "vel_east_mps": st.floats(-60, 60, **finite),
        "vel_up_mps": st.floats(-60, 60, **finite),
        "roll_rad": st.floats(-3.0, 3.0, **finite),
        "pitch_rad": st.floats(-1.5, 1.5, **finite),
        "azimuth_rad": st.floats(0, 6.28, **finite),
        "azimuth_rate_radps": st.floats(-5, 5, **finite),
        "ins_status": st.integers(0, 255),
        "position_type": st.integers(0, 255),
    }
)


@settings(max_examples=200, deadline=None)
@given(ins_values)
def test_ins_pva_roundtrip(v: dict) -> None:
    codec = Codec(CFG)
    frames = codec.encode_ins_pva(**v)
    assert len(frames) == 5 and all(f.is_extended_id and f.dlc == 8 for f in frames)
    out = [codec.decode(f, "drive") for f in frames]
    assert all(o is None for o in out[:-1]) and out[-1] is not None, dict(codec.errors)
    s = out[-1].signals
    deg = math.radians
    assert abs(s["latitude_deg"] - v["latitude_deg"]) <= LATLON_STEP / 2 + 1e-12
    dlon = (s["longitude_deg"] - v["longitude_deg"] + 180.0) % 360.0 - 180.0  # +180 deg is sent as -180
    assert abs(dlon) <= LATLON_STEP / 2 + 1e-12
    assert abs(s["gps_week_time_s"] - v["gps_week_time_s"]) <= 0.0005 + 1e-9
    assert abs(s["height_m"] - v["height_m"]) <= 0.00005 + 1e-9
    for k in ("vel_north_mps", "vel_east_mps", "vel_up_mps"):
        assert abs(s[k] - v[k]) <= 0.001 + 1e-12
    for k in ("roll_rad", "pitch_rad", "azimuth_rate_radps"):
        assert abs(s[k] - v[k]) <= deg(0.005) + 1e-12
    daz = (s["azimuth_rad"] - v["azimuth_rad"] + math.pi) % (2 * math.pi) - math.pi
    assert abs(daz) <= deg(0.005) + 1e-12
    assert s["ins_status"] == v["ins_status"] and s["position_type"] == v["position_type"]
    assert not codec.errors


@pytest.mark.parametrize("lon", [180.0, 180.0 - 1e-11, -180.0, 540.0, 179.9999999, -179.9999999])
def test_ins_pva_longitude_at_the_antimeridian(lon: float) -> None:
    """The 40-bit longitude (180/2^39 deg) holds -180 but not +180: +180 deg goes out as -180 deg."""
    codec = Codec(CFG)
    zero = {k: 0.0 for k in ("gps_week_time_s", "latitude_deg", "height_m", "vel_north_mps")}
    zero |= {k: 0.0 for k in ("vel_east_mps", "vel_up_mps", "roll_rad", "pitch_rad", "azimuth_rad")}
    frames = codec.encode_ins_pva(longitude_deg=lon, azimuth_rate_radps=0.0, **zero)
    out = [codec.decode(f, "drive") for f in frames][-1]
    assert out is not None, dict(codec.errors)
    got = out.signals["longitude_deg"]
    assert -180.0 <= got < 180.0
    assert abs((got - lon + 180.0) % 360.0 - 180.0) <= LATLON_STEP / 2 + 1e-12


@given(st.floats(-90, 90, **finite), st.floats(-180, 180, **finite))
def test_gnss_position_roundtrip(lat: float, lon: float) -> None:
    d = _one(CODEC, CODEC.encode_gnss_position(lat, lon), "drive")
    assert abs(d.signals["latitude_deg"] - lat) <= 0.5e-7 + 1e-12
    assert abs(d.signals["longitude_deg"] - lon) <= 0.5e-7 + 1e-12


@given(st.floats(0, 6.283, **finite), st.floats(0, 600, **finite), st.integers(0, 255))
def test_gnss_cog_sog_roundtrip(cog: float, sog: float, sid: int) -> None:
    msg = CODEC.encode_gnss_cog_sog(cog, sog, sid)
    assert msg.data[6:8] == b"\xff\xff" and msg.data[1] & 0xFC == 0xFC
    d = _one(CODEC, msg, "drive")
    assert d.signals["sid"] == sid and d.signals["cog_reference"] == "true"
    assert abs(d.signals["cog_rad"] - cog) <= 0.00005 + 1e-12
    assert abs(d.signals["sog_mps"] - sog) <= 0.005 + 1e-12


def test_canopen_service_frames() -> None:
    c = Codec(CFG)
    s = _one(c, c.encode_sync(), "leg")
    assert s.kind == "sync" and c.encode_sync().arbitration_id == 0x080 and c.encode_sync().dlc == 0
    n = _one(c, c.encode_nmt("start", 0), "drive")
    assert n.signals == {"command": 1, "command_name": "start", "target_node": 0}
    assert bytes(c.encode_nmt(129, 0x23).data) == bytes([129, 0x23])
    h = _one(c, c.encode_heartbeat(0x46, "pre_operational"), "leg")
    assert h.device == "leg4.cyl6" and h.signals["state"] == 127 and h.frame == "LEG4_CYL6_HEARTBEAT"
    assert c.encode_heartbeat(3, 5).arbitration_id == 0x703
    e = _one(c, c.encode_emcy(2, 0x2310, 0x03, 0x0102030405), "drive")
    assert e.kind == "emcy" and e.signals == {
        "error_code": 0x2310,
        "error_register": 3,
        "manufacturer": 0x0102030405,
    }
    assert not c.errors


def test_gateway_status_counter_and_crc() -> None:
    tx, rx = Codec(CFG), Codec(CFG)
    msgs = [tx.encode_gateway_status("running", i % 2, "widen", 0.0123, True) for i in range(20)]
    counters = [m.data[1] & 0x0F for m in msgs]
    assert counters == [i % 15 for i in range(20)]
    got = [rx.decode(m, "drive") for m in msgs]
    assert all(g is not None for g in got)
    assert got[3].signals == {
        "mode": "running",
        "gamma": 1,
        "behaviour": "widen",
        "solve_s": 0.0123,
        "solver_ok": True,
        "counter": 3,
    }
    # corrupt one bit -> bad_crc; repeat -> counter_repeat; skip -> counter_skip (then re-synchronised)
    bad = bytearray(tx.encode_gateway_status("running", 0, "track").data)
    bad[3] ^= 0x01
    assert rx.decode(can.Message(arbitration_id=0x120, data=bad, is_extended_id=False), "drive") is None
    assert rx.errors["bad_crc"] == 1
    # the corrupted frame counts as lost: the next one is a skip, the one after it is accepted again
    assert rx.decode(tx.encode_gateway_status("running", 0, "track"), "drive") is None
    assert rx.errors["counter_skip"] == 1
    m21 = tx.encode_gateway_status("running", 0, "track")
    assert rx.decode(m21, "drive") is not None
    assert rx.decode(m21, "drive") is None and rx.errors["counter_repeat"] == 1
    tx.encode_gateway_status("running", 0, "track")  # lost on the way
    assert rx.decode(tx.encode_gateway_status("running", 0, "track"), "drive") is None
    assert rx.errors["counter_skip"] == 2
    assert rx.decode(tx.encode_gateway_status("stopped", 0, "hold"), "drive").signals["mode"] == "stopped"


def test_status_crc_is_the_documented_e2e_p01_crc() -> None:
    from hil_gateway.can.crc import crc8_j1850

    m = Codec(CFG).encode_gateway_status("ready", 0, "track")
    data = bytes(m.data)
    # E2E profile 1: J1850 polynomial, initial value 0, no final XOR, over Data ID 0x0120 low byte first
    assert data[0] == crc8_j1850(bytes([0x20, 0x01]) + data[1:], 0x00, 0x00)
    assert data[1:5] == bytes([0, 1, 0, 0])


def test_status_frames_pass_the_third_party_e2e_profile1_check() -> None:
    """Every status frame the codec sends is accepted by autosar-e2e's profile 1 check (DATAID_BOTH)."""
    from e2e import p01

    tx = Codec(CFG)
    modes, behaviours = (
        ("init", "ready", "running", "degraded", "stopped", "fault"),
        ("track", "widen", "hold"),
    )
    frames = [
        bytes(tx.encode_gateway_status(modes[k % 6], k % 2, behaviours[k % 3], 1e-4 * k, k % 5 != 0).data)
        for k in range(2328)
    ]
    accepted = sum(p01.e2e_p01_check(bytearray(f), CFG.gateway.status_data_id, length=8) for f in frames)
    assert accepted == len(frames)
    assert not any(
        p01.e2e_p01_check(bytearray(f), CFG.gateway.status_data_id + 1, length=8) for f in frames[:50]
    )
    # and the other way round: frames protected by the package (its own counter) decode with our codec
    rx, data = Codec(CFG), bytearray(frames[0])
    for _ in range(40):
        p01.e2e_p01_protect(data, CFG.gateway.status_data_id, length=8, increment_counter=True)
        assert rx.decode(can.Message(arbitration_id=0x120, data=bytes(data), is_extended_id=False), "drive")
    assert not rx.errors


@pytest.mark.parametrize(
    ("call", "needle"),
    [
        (lambda c: c.encode_drive_command(1, 0x0F, 15.1), "TargetTorque"),
        (lambda c: c.encode_drive_command(1, 0x0F, float("nan")), "not finite"),
        (lambda c: c.encode_drive_command(9, 0x0F, 1.0), "node 9"),
        (lambda c: c.encode_drive_command(1, 0x10000, 1.0), "controlword"),
        (lambda c: c.encode_cylinder_command(1, 0x0F, 0.1), "node 1"),
        (lambda c: c.encode_cylinder_command(0x11, 0x0F, 3000.0), "TargetPosition"),
        (lambda c: c.encode_gnss_position(91.0, 0.0), "Latitude"),
        (lambda c: c.encode_gateway_status("flying", 0, "track"), "flying"),
        (lambda c: c.encode_gateway_status("running", 2, "track"), "gamma"),
        (lambda c: c.encode_heartbeat(0x11, "sleeping"), "sleeping"),
        (lambda c: c.encode_nmt("jump"), "jump"),
    ],
)
def test_encoders_raise_clear_value_errors(call, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        call(Codec(CFG))


def _ins_kwargs() -> dict:
    return dict(
        gps_week_time_s=1.0,
        latitude_deg=39.97,
        longitude_deg=116.316,
        height_m=50.0,
        vel_north_mps=0.0,
        vel_east_mps=0.0,
        vel_up_mps=0.0,
        roll_rad=0.0,
        pitch_rad=0.0,
        azimuth_rad=0.0,
        azimuth_rate_radps=0.0,
    )


def test_ins_pva_pitch_out_of_range_raises() -> None:
    with pytest.raises(ValueError, match="Pitch"):
        Codec(CFG).encode_ins_pva(**{**_ins_kwargs(), "pitch_rad": 2.0})


def test_bad_frames_are_counted_per_reason() -> None:
    c = Codec(CFG)

    def m(i, data, ext=False, **kw):
        return can.Message(arbitration_id=i, data=data, is_extended_id=ext, **kw)

    assert c.decode(m(0x7FF, b"\x00"), "drive") is None
    assert c.errors["unknown_id"] == 1
    assert c.decode(m(0x181, b"\x00\x00\x00"), "drive") is None  # TPDO1 of drive 1 is 4 bytes
    assert c.errors["bad_length"] == 1
    assert (
        c.decode(m(0x181, (0).to_bytes(2, "little") + (3001).to_bytes(2, "little", signed=True)), "drive")
        is None
    )
    assert c.errors["out_of_range"] == 1
    assert c.decode(m(0x211, bytes(6)), "drive") is None  # cylinder RPDO on the drive bus
    assert c.errors["unknown_id"] == 2
    assert c.decode(m(0x181, bytes(4)), "nosuchbus") is None
    assert c.errors["unknown_bus"] == 1
    assert c.decode(m(0x181, b"", is_remote_frame=True, dlc=4), "drive") is None
    assert c.errors["remote_frame"] == 1
    assert c.decode(can.Message(is_error_frame=True), "drive") is None
    assert c.errors["error_frame"] == 1
    pos = c.encode_gnss_position(100.0 - 10.0, 0.0)
    nav = m(pos.arbitration_id, (0x7FFFFFFF).to_bytes(4, "little") + bytes(4), True)  # "not available"
    assert c.decode(nav, "drive") is None and c.errors["out_of_range"] == 2
    other = m((pos.arbitration_id & ~0xFF) | 0x81, bytes(8), True)  # same PGN, another source
    assert c.decode(other, "drive") is None and c.ignored["foreign_source"] == 1
    assert c.decode(m(0x18EAFF80, bytes(3), True), "drive") is None  # PGN 59904 request: not ours
    assert c.errors["unknown_id"] == 3
    assert c.decode(m(0x701, bytes([3])), "drive") is not None  # heartbeat value 3: decodes, name unknown


def test_fast_packet_with_a_lost_piece_is_dropped_and_counted() -> None:
    c = Codec(CFG)
    first = c.encode_ins_pva(**_ins_kwargs())
    second = c.encode_ins_pva(**{**_ins_kwargs(), "height_m": 51.0})
    for f in first[:2] + first[3:]:
        assert c.decode(f, "drive") is None
    out = [c.decode(f, "drive") for f in second]
    assert out[-1] is not None and out[-1].signals["height_m"] == pytest.approx(51.0)
    assert c.errors == {"fast_packet_incomplete": 1}


def test_fast_packet_survives_interleaved_drive_traffic() -> None:
    c = Codec(CFG)
    frames = c.encode_ins_pva(**_ins_kwargs())
    others = [c.encode_drive_status(n, 0x27, 1.0) for n in D.nodes] + [c.encode_sync()]
    got = []
    for i, f in enumerate(frames):
        got.append(c.decode(f, "drive"))
        got.append(c.decode(others[i], "drive"))
    kinds = [g.kind for g in got if g is not None]
    assert kinds.count("ins_pva") == 1 and kinds.count("drive_status") == 4 and not c.errors


@settings(max_examples=500, deadline=None)
@given(
    st.integers(0, 2**29 - 1),
    st.booleans(),
    st.binary(max_size=8),
    st.sampled_from(["drive", "leg", "x"]),
    st.one_of(st.none(), st.integers(0, 15)),
)
def test_random_frames_never_raise(can_id: int, ext: bool, data: bytes, bus: str, dlc) -> None:
    c = CODEC
    if not ext:
        can_id &= 0x7FF
    msg = can.Message(arbitration_id=can_id, is_extended_id=ext, data=data, check=False)
    if dlc is not None:
        msg.dlc = dlc
    before = sum(c.errors.values()) + sum(c.ignored.values())
    out = c.decode(msg, bus)
    assert out is None or out.kind
    assert c.errors["decode_error"] == 0  # every drop has a specific reason, no internal exception
    if out is None:
        assert sum(c.errors.values()) + sum(c.ignored.values()) >= before


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([0x000, 0x080, 0x120, 0x181, 0x201, 0x281, 0x701, 0x081, 0x191, 0x211]),
    st.binary(max_size=8),
)
def test_random_payloads_on_known_ids_never_raise(can_id: int, data: bytes) -> None:
    for bus in ("drive", "leg"):
        CODEC.decode(can.Message(arbitration_id=can_id, is_extended_id=False, data=data), bus)
    assert CODEC.errors["decode_error"] == 0


def test_other_node_ids_work_without_regenerating_the_dbc() -> None:
    cfg = dataclasses.replace(
        CFG,
        drives=DrivesConfig(nodes=(21, 22, 23, 24)),
        cylinders=CylindersConfig(
            nodes=tuple(tuple(0x50 + 6 * leg + c for c in range(6)) for leg in range(4))
        ),
    )
    c = Codec(cfg)
    m = c.encode_drive_command(c.drive_node(3), 0x0F, 2.0)
    assert m.arbitration_id == 0x200 + 23
    d = c.decode(m, "drive")
    assert d.device == "drive3" and d.frame == "DRIVE3_RPDO1"
    assert c.decode(can.Message(arbitration_id=0x201, data=bytes(4), is_extended_id=False), "drive") is None
    assert c.errors["unknown_id"] == 1


def test_everything_on_one_bus() -> None:
    cfg = dataclasses.replace(
        CFG, buses={"drive": CFG.buses["drive"]}, cylinders=dataclasses.replace(CFG.cylinders, bus="drive")
    )
    c = Codec(cfg)
    d = c.decode(c.encode_cylinder_status(0x36, 0x1237, 0.05), "drive")
    assert d.device == "leg3.cyl6" and d.signals["position_m"] == pytest.approx(0.05)


def _status_with(data: bytearray) -> can.Message:
    """A status frame with ``data`` and a CRC recomputed over it (a well-formed frame of a bad sender)."""
    from hil_gateway.can.crc import e2e_p01_crc

    data[0] = e2e_p01_crc(CFG.gateway.status_data_id, bytes(data[1:]))
    return can.Message(arbitration_id=0x120, data=bytes(data), is_extended_id=False)


def test_status_counter_15_is_a_bad_counter_not_out_of_range() -> None:
    rx = Codec(CFG)
    data = bytearray(Codec(CFG).encode_gateway_status("running", 0, "track").data)
    data[1] = (data[1] & 0xF0) | 0x0F  # E2E profile 1 counters run 0..14; 15 is invalid
    assert rx.decode(_status_with(data), "drive") is None
    assert dict(rx.errors) == {"bad_counter": 1}


def test_status_crc_is_checked_before_ranges() -> None:
    """A corrupted frame whose bits also break a range is one bad_crc, never out_of_range as well."""
    rx = Codec(CFG)
    data = bytearray(Codec(CFG).encode_gateway_status("running", 0, "track").data)
    data[1] |= 0x0F  # counter 15 (out of the DBC range) and the CRC no longer matches
    assert (
        rx.decode(can.Message(arbitration_id=0x120, data=bytes(data), is_extended_id=False), "drive") is None
    )
    assert dict(rx.errors) == {"bad_crc": 1}


@settings(max_examples=400, deadline=None)
@given(st.binary(min_size=8, max_size=8))
def test_each_bad_status_frame_is_counted_under_one_reason(data: bytes) -> None:
    rx = Codec(CFG)
    out = rx.decode(can.Message(arbitration_id=0x120, data=data, is_extended_id=False), "drive")
    assert sum(rx.errors.values()) == (0 if out is not None else 1), dict(rx.errors)


def test_sdo_frames_decode_as_their_node_request_and_response():
    from hil_gateway.can.sdo import SdoAbort, abort_frame, expedited_upload_response, upload_request

    cfg = CFG
    codec = Codec(cfg)
    node = cfg.cylinders.nodes[1][2]  # leg 2, cylinder 3
    req = can.Message(arbitration_id=0x600 + node, data=upload_request(0x1018, 1), is_extended_id=False)
    d = codec.decode(req, cfg.cylinders.bus)
    assert (d.kind, d.device, d.node) == ("sdo_request", "leg2.cyl3", node)
    assert d.signals == {"command": 0x40, "index": 0x1018, "subindex": 1, "data": 0}
    ans = expedited_upload_response(0x6061, 0, bytes([10]))
    d = codec.decode(
        can.Message(arbitration_id=0x580 + cfg.drives.nodes[0], data=ans, is_extended_id=False), "drive"
    )
    assert (d.kind, d.device, d.signals["index"], d.signals["data"]) == ("sdo_response", "drive1", 0x6061, 10)
    abort = abort_frame(0x2000, 0, SdoAbort.OBJECT_DOES_NOT_EXIST)
    d = codec.decode(can.Message(arbitration_id=0x580 + node, data=abort, is_extended_id=False), "leg")
    assert d.signals["command"] == 0x80 and d.signals["data"] == int(SdoAbort.OBJECT_DOES_NOT_EXIST)
    assert not codec.errors
