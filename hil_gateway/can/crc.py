"""CRC-8 SAE J1850 and the AUTOSAR E2E profile 1 counter + CRC of the gateway status frame.

CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final XOR 0xFF, not reflected (AUTOSAR
SWS CRC Library, Crc_CalculateCRC8; catalogue check value of "123456789" is 0x4B).

E2E profile 1 (``E2E_P01_DATAID_BOTH``, CRC in byte 0, counter in the low nibble of byte 1): the frame is
protected and checked by the third-party ``autosar-e2e`` package (``e2e.p01``), so the status frame is what
any profile 1 receiver accepts. Its CRC is the J1850 polynomial chained as the profile prescribes
(Crc_CalculateCRC8 with start value 0xFF and "not the first call" over Data ID low byte, Data ID high byte,
then bytes 1..7), which comes out as initial value 0x00 and no final XOR; :func:`e2e_p01_crc` computes the
same value without the package (tested against it).
"""

from __future__ import annotations

from dataclasses import dataclass

from e2e import p01

J1850_POLY = 0x1D
J1850_INIT = 0xFF
J1850_XOROUT = 0xFF
E2E_P01_CRC_INIT = 0x00  # the profile's chained J1850 calls start from 0xFF ^ 0xFF
E2E_P01_CRC_XOROUT = 0x00  # and the final XOR of the library cancels the profile's
E2E_COUNTER_MODULO = 15  # E2E profile 1: counter 0..14, 15 is invalid
E2E_P01_LENGTH = 8  # the protected frame, bytes: CRC in byte 0, counter in the low nibble of byte 1


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table(J1850_POLY)


def crc8_j1850(data: bytes | bytearray, init: int = J1850_INIT, xorout: int = J1850_XOROUT) -> int:
    """CRC-8 SAE J1850 of ``data`` (defaults: init 0xFF, final XOR 0xFF)."""
    crc = init & 0xFF
    for b in data:
        crc = _TABLE[crc ^ b]
    return crc ^ xorout


def e2e_p01_crc(data_id: int, payload_wo_crc: bytes | bytearray) -> int:
    """E2E profile 1 CRC (DATAID_BOTH): the J1850 polynomial with initial value 0x00 and no final XOR
    over Data ID low byte, Data ID high byte, then the payload without its CRC byte."""
    head = bytes((data_id & 0xFF, (data_id >> 8) & 0xFF))
    return crc8_j1850(head + bytes(payload_wo_crc), E2E_P01_CRC_INIT, E2E_P01_CRC_XOROUT)


def e2e_p01_protect(frame: bytearray, data_id: int) -> None:
    """Write the E2E profile 1 CRC into byte 0 of an 8-byte ``frame`` whose counter (low nibble of byte 1)
    is already set (``autosar-e2e``'s ``e2e_p01_protect``, DATAID_BOTH, counter not incremented)."""
    p01.e2e_p01_protect(
        frame, data_id, data_id_mode=p01.E2E_P01_DATAID_BOTH, length=E2E_P01_LENGTH, increment_counter=False
    )


def e2e_p01_check(frame: bytes | bytearray, data_id: int) -> bool:
    """True when ``autosar-e2e``'s profile 1 check accepts an 8-byte ``frame``: byte 0 is its CRC and the
    counter is valid (0..14)."""
    return bool(
        p01.e2e_p01_check(
            bytearray(frame), data_id, data_id_mode=p01.E2E_P01_DATAID_BOTH, length=E2E_P01_LENGTH
        )
    )


def e2e_p01_reject_reason(frame: bytes | bytearray, data_id: int) -> str | None:
    """None when the profile 1 check accepts ``frame``; else ``"bad_counter"`` (a correct CRC over the
    invalid counter 15) or ``"bad_crc"``."""
    if e2e_p01_check(frame, data_id):
        return None
    if frame[1] & 0x0F == E2E_COUNTER_MODULO and e2e_p01_crc(data_id, frame[1:]) == frame[0]:
        return "bad_counter"
    return "bad_crc"


@dataclass
class E2eCounterCheck:
    """Receiver side of the alive counter: classifies each received counter value.

    ``check(counter)`` returns "ok", "initial", "counter_repeat", "counter_skip" or "bad_counter"; on a
    skip the receiver re-synchronises to the received value (so the next consecutive frame is ok).
    """

    last: int | None = None

    def check(self, counter: int) -> str:
        if not 0 <= counter < E2E_COUNTER_MODULO:
            return "bad_counter"
        if self.last is None:
            self.last = counter
            return "initial"
        delta = (counter - self.last) % E2E_COUNTER_MODULO
        self.last = counter
        if delta == 0:
            return "counter_repeat"
        if delta != 1:
            return "counter_skip"
        return "ok"
