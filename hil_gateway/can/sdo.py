"""CiA 301 SDO protocol: command specifiers, abort codes, and the frames of expedited and segmented
transfers (the emulator's server, ``plant_emulator.sdo``, and the gateway's client,
``hil_gateway.service.commissioning``, build and parse frames with these). Standard library only.

Frame layout (8 bytes): byte 0 command, bytes 1-2 index (little-endian), byte 3 sub-index, bytes 4-7 data;
a segment carries 7 data bytes after the command byte.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

# client command specifiers (ccs, bits 5-7 of byte 0 of a request)
CCS_DOWNLOAD_SEGMENT = 0
CCS_INITIATE_DOWNLOAD = 1
CCS_INITIATE_UPLOAD = 2
CCS_UPLOAD_SEGMENT = 3
CCS_ABORT = 4
# server command specifiers (scs) of a response
SCS_UPLOAD_SEGMENT = 0
SCS_DOWNLOAD_SEGMENT = 1
SCS_INITIATE_UPLOAD = 2
SCS_INITIATE_DOWNLOAD = 3
SCS_ABORT = 4

EXPEDITED = 0x02  # e bit
SIZE_INDICATED = 0x01  # s bit
TOGGLE = 0x10  # t bit of a segment
NO_MORE_SEGMENTS = 0x01  # c bit of a segment


class SdoAbort(enum.IntEnum):
    """SDO abort codes (CiA 301) the code base uses."""

    TOGGLE_BIT = 0x05030000
    TIMEOUT = 0x05040000
    COMMAND_UNKNOWN = 0x05040001
    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001
    READ_ONLY = 0x06010002
    OBJECT_DOES_NOT_EXIST = 0x06020000
    CANNOT_MAP = 0x06040041
    PDO_LENGTH_EXCEEDED = 0x06040042
    LENGTH_MISMATCH = 0x06070010
    SUBINDEX_DOES_NOT_EXIST = 0x06090011
    VALUE_RANGE = 0x06090030
    GENERAL = 0x08000000
    DEVICE_STATE = 0x08000022


@dataclass(frozen=True)
class SdoRequest:
    """A parsed request (client -> server): ccs, the flag bits of byte 0, index, sub-index, data bytes 4-7
    (segments: bytes 1-7 in ``segment``)."""

    ccs: int
    flags: int
    index: int
    subindex: int
    data: bytes
    segment: bytes


def parse_request(data: bytes) -> SdoRequest | None:
    """The request of an SDO frame, or None when it is not 8 bytes long (CiA 301: SDO frames are 8 bytes)."""
    if len(data) != 8:
        return None
    index, sub = struct.unpack_from("<HB", data, 1)
    return SdoRequest(data[0] >> 5, data[0] & 0x1F, index, sub, bytes(data[4:8]), bytes(data[1:8]))


def _frame(cmd: int, index: int, subindex: int, payload: bytes = b"") -> bytes:
    return struct.pack("<BHB", cmd, index, subindex) + payload.ljust(4, b"\x00")


def abort_frame(index: int, subindex: int, code: int) -> bytes:
    """Abort transfer (either direction)."""
    return _frame(SCS_ABORT << 5, index, subindex, struct.pack("<I", code))


def upload_request(index: int, subindex: int) -> bytes:
    """Initiate upload request (client)."""
    return _frame(CCS_INITIATE_UPLOAD << 5, index, subindex)


def upload_segment_request(toggle: bool) -> bytes:
    """Upload segment request (client), toggle bit ``toggle``."""
    return bytes([CCS_UPLOAD_SEGMENT << 5 | (TOGGLE if toggle else 0)]) + bytes(7)


def expedited_download_request(index: int, subindex: int, value: bytes) -> bytes:
    """Expedited initiate download with size indicated (client), 1..4 data bytes."""
    if not 1 <= len(value) <= 4:
        raise ValueError(f"expedited SDO carries 1..4 bytes, got {len(value)}")
    n = 4 - len(value)
    return _frame(CCS_INITIATE_DOWNLOAD << 5 | n << 2 | EXPEDITED | SIZE_INDICATED, index, subindex, value)


def expedited_upload_response(index: int, subindex: int, value: bytes) -> bytes:
    """Initiate upload response carrying 1..4 bytes (server)."""
    n = 4 - len(value)
    return _frame(SCS_INITIATE_UPLOAD << 5 | n << 2 | EXPEDITED | SIZE_INDICATED, index, subindex, value)


def segmented_upload_response(index: int, subindex: int, size: int) -> bytes:
    """Initiate upload response announcing a segmented transfer of ``size`` bytes (server)."""
    return _frame(SCS_INITIATE_UPLOAD << 5 | SIZE_INDICATED, index, subindex, struct.pack("<I", size))


def upload_segment_response(toggle: bool, chunk: bytes, last: bool) -> bytes:
    """One upload segment of up to 7 bytes (server)."""
    n = 7 - len(chunk)
    cmd = SCS_UPLOAD_SEGMENT << 5 | (TOGGLE if toggle else 0) | n << 1 | (NO_MORE_SEGMENTS if last else 0)
    return bytes([cmd]) + chunk.ljust(7, b"\x00")


def download_response(index: int, subindex: int) -> bytes:
    """Initiate download response (server)."""
    return _frame(SCS_INITIATE_DOWNLOAD << 5, index, subindex)


@dataclass(frozen=True)
class SdoResponse:
    """A parsed server response: scs, flag bits, index, sub-index, bytes 4-7 (``segment``: bytes 1-7)."""

    scs: int
    flags: int
    index: int
    subindex: int
    data: bytes
    segment: bytes

    @property
    def abort_code(self) -> int | None:
        """The abort code of an abort frame, else None."""
        return struct.unpack("<I", self.data)[0] if self.scs == SCS_ABORT else None

    def expedited_value(self) -> bytes | None:
        """The data of an expedited initiate upload response (size indicated or all 4 bytes), else None."""
        if self.scs != SCS_INITIATE_UPLOAD or not self.flags & EXPEDITED:
            return None
        n = (self.flags >> 2) & 0x3 if self.flags & SIZE_INDICATED else 0
        return self.data[: 4 - n]


def parse_response(data: bytes) -> SdoResponse | None:
    """The response of an SDO frame, or None when it is not 8 bytes long."""
    if len(data) != 8:
        return None
    index, sub = struct.unpack_from("<HB", data, 1)
    return SdoResponse(data[0] >> 5, data[0] & 0x1F, index, sub, bytes(data[4:8]), bytes(data[1:8]))


def abort_text(code: int) -> str:
    """A readable name of an abort code (``0x06020000 object_does_not_exist``)."""
    try:
        return f"0x{code:08X} {SdoAbort(code).name.lower()}"
    except ValueError:
        return f"0x{code:08X}"
