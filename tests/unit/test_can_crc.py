"""CRC-8 SAE J1850 vectors (AUTOSAR SWS CRC Library) and the E2E profile 1 style counter check."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil_gateway.can.crc import E2eCounterCheck, crc8_j1850, e2e_p01_crc

# AUTOSAR SWS CRC Library, "8-bit SAE J1850 CRC Calculation" check values (poly 0x1D, init/xor 0xFF)
AUTOSAR_J1850_VECTORS = [
    ("00000000", 0x59),
    ("F20183", 0x37),
    ("0FAA0055", 0x79),
    ("00FF5511", 0xB8),
    ("332255AABBCCDDEEFF", 0xCB),
    ("926B55", 0x8C),
    ("FFFFFFFF", 0x74),
]


@pytest.mark.parametrize(("data", "crc"), AUTOSAR_J1850_VECTORS)
def test_autosar_j1850_vectors(data: str, crc: int) -> None:
    assert crc8_j1850(bytes.fromhex(data)) == crc


def test_catalogue_check_value() -> None:
    # CRC-8/SAE-J1850 check value of the CRC catalogue (reveng): "123456789" -> 0x4B
    assert crc8_j1850(b"123456789") == 0x4B


def _bitwise_j1850(data: bytes) -> int:
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@given(st.binary(max_size=64))
def test_table_matches_bitwise(data: bytes) -> None:
    assert crc8_j1850(data) == _bitwise_j1850(data)


@given(st.integers(0, 0xFFFF), st.binary(min_size=7, max_size=7), st.integers(0, 55))
def test_e2e_crc_detects_any_single_bit_flip(data_id: int, body: bytes, bit: int) -> None:
    crc = e2e_p01_crc(data_id, body)
    flipped = bytearray(body)
    flipped[bit // 8] ^= 1 << (bit % 8)
    assert e2e_p01_crc(data_id, bytes(flipped)) != crc


def test_e2e_crc_covers_the_data_id() -> None:
    body = bytes(7)
    assert e2e_p01_crc(0x0120, body) != e2e_p01_crc(0x0121, body)
    assert e2e_p01_crc(0x0120, body) == crc8_j1850(bytes([0x20, 0x01]) + body, 0x00, 0x00)


@given(st.integers(0, 0xFFFF), st.binary(min_size=7, max_size=7))
def test_e2e_crc_is_the_one_of_autosar_e2e_profile1(data_id: int, body: bytes) -> None:
    from e2e import p01

    frame = bytearray(b"\x00" + body)
    p01.e2e_p01_protect(frame, data_id, length=8, increment_counter=False)
    assert frame[0] == e2e_p01_crc(data_id, body)


def test_counter_check_sequence() -> None:
    chk = E2eCounterCheck()
    assert chk.check(3) == "initial"
    assert chk.check(4) == "ok"
    assert chk.check(4) == "counter_repeat"
    assert chk.check(7) == "counter_skip"
    assert chk.check(8) == "ok"  # re-synchronised on the skip
    assert chk.check(15) == "bad_counter"
    assert chk.check(14) == "counter_skip"
    assert chk.check(0) == "ok"  # 14 -> 0 wraps (modulo 15)
