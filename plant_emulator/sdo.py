"""The CANopen side of one emulated node: its object dictionary (from the EDS) and its SDO server.

Written for the emulator's bus model rather than taking the ``canopen`` package's ``LocalNode``: that one
runs on its own ``canopen.Network`` (a python-can notifier thread answering at wall-clock time), where the
emulator serves a ``BusSet`` from one loop and, in lockstep, frames are handled in the order the loop reads
them; an SDO answer here is produced inside :meth:`Emulator.handle` like every other frame, deterministic
and on any ``BusSet`` (the demo's direct buses too).

Served (CiA 301): expedited upload and download, segmented upload (strings such as 0x1008); segmented
download and block transfer are answered with abort 0x05040001. Abort codes: 0x06020000 / 0x06090011
object / sub-index does not exist, 0x06010002 read only, 0x06010001 write only, 0x06070010 length
mismatch, 0x06090030 value range, 0x06040041 / 0x06040042 PDO mapping, 0x08000022 device state.

Device rules: writing 0x6060 sets the mode of operation (one of 0x6502's modes, or 0; 0x6061 follows at
once); 0x1017 sets the heartbeat producer time; TPDO communication (COB-ID, valid bit) and mapping are
writable in NMT PRE-OPERATIONAL with the PDO disabled (COB-ID bit 31) and sub 0 = 0 while entries are
written (the CiA 301 procedure); the RPDO mappings are fixed (read only).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from hil_gateway.can.cia402 import (
    PDO_COB_ID_INVALID,
    NmtState,
    OdIndex,
    modes_in_bits,
)
from hil_gateway.can.eds import NodePdos, ObjectDictionary, OdEntry, read_eds
from hil_gateway.can.sdo import (
    CCS_ABORT,
    CCS_INITIATE_DOWNLOAD,
    CCS_INITIATE_UPLOAD,
    CCS_UPLOAD_SEGMENT,
    EXPEDITED,
    SIZE_INDICATED,
    TOGGLE,
    SdoAbort,
    abort_frame,
    download_response,
    expedited_upload_response,
    parse_request,
    segmented_upload_response,
    upload_segment_response,
)
from hil_gateway.errors import HilError

_TPDO_COM = range(0x1800, 0x1A00)
_TPDO_MAP = range(0x1A00, 0x1C00)
MAX_PDO_BITS = 64


class _Abort(HilError):
    """An SDO request the server refuses (internal: answered with an abort frame, never raised out)."""

    def __init__(self, code: int) -> None:
        super().__init__(f"0x{code:08X}")
        self.code = code


@dataclass
class _Upload:
    index: int
    subindex: int
    data: bytes
    offset: int = 0
    toggle: bool = False


@dataclass
class CanopenNode:
    """Object dictionary and SDO server of one node.

    Args:
        od: the node's object dictionary (:func:`from_eds`).
        default_pdos: the PDO layouts the DBC gives the node's frames (the codec encodes those).
        nmt_state: returns the node's NMT state (mapping changes need PRE-OPERATIONAL).
        on_mode: called with the new mode of operation after a write of 0x6060.
        on_heartbeat: called with the new producer heartbeat time (s) after a write of 0x1017.
    """

    od: ObjectDictionary
    default_pdos: NodePdos
    nmt_state: Callable[[], NmtState]
    on_mode: Callable[[int], None] = lambda mode: None
    on_heartbeat: Callable[[float], None] = lambda period_s: None
    stats: Counter = field(default_factory=Counter)
    _upload: _Upload | None = None
    _tpdo_data: dict[int, bytes] = field(default_factory=dict)  # the last TPDO frames, not yet in the OD
    _tpdo_plan: dict[int, tuple[int, tuple[int, ...], bool]] | None = None  # see _plan
    _passthrough: tuple[object, tuple[int, ...]] = (None, ())  # (the plan it was read from, COB-IDs)

    @classmethod
    def from_eds(
        cls,
        path: str | Path,
        node_id: int,
        default_pdos: NodePdos,
        nmt_state: Callable[[], NmtState],
        **kwargs: object,
    ) -> CanopenNode:
        """The node ``node_id`` described by the EDS ``path``; its serial number (0x1018 sub 4) is its id."""
        od = read_eds(path, node_id)
        serial = od.get(OdIndex.IDENTITY, 4)
        if serial is not None:
            serial.default = serial.value = node_id
        return cls(od, default_pdos, nmt_state, **kwargs)  # type: ignore[arg-type]

    # ---- values the device updates ----------------------------------------------------------------
    def set_default(self, index: int, subindex: int, value: int) -> None:
        """Set a value and make it the one a reset restores (configuration such as 0x1017, 0x6076)."""
        e = self.od.get(index, subindex)
        if e is not None:
            e.value = e.default = value
            self._tpdo_plan = None

    def reset(self) -> None:
        """NMT reset: every object back to its default, no transfer pending."""
        self.od.reset()
        self._upload = None
        self._tpdo_plan = None

    @property
    def mode(self) -> int:
        """Mode of operation display (0x6061)."""
        return int(self.od.value(OdIndex.MODES_OF_OPERATION_DISPLAY))

    # ---- SDO server -------------------------------------------------------------------------------
    def handle_sdo(self, data: bytes) -> bytes | None:
        """The response to one SDO request frame (None: no answer, e.g. to a client's abort)."""
        req = parse_request(data)
        if req is None:
            self.stats["sdo_bad_length"] += 1
            return None
        self.store_tpdo_values()  # an upload reads what the TPDOs last carried
        if req.ccs == CCS_ABORT:
            self._upload = None
            self.stats["sdo_client_abort"] += 1
            return None
        if req.ccs == CCS_UPLOAD_SEGMENT:
            return self._upload_segment(bool(req.flags & TOGGLE))
        self._upload = None
        try:
            if req.ccs == CCS_INITIATE_UPLOAD:
                return self._initiate_upload(req.index, req.subindex)
            if req.ccs == CCS_INITIATE_DOWNLOAD:
                if not req.flags & EXPEDITED:
                    raise _Abort(SdoAbort.COMMAND_UNKNOWN)  # segmented download: not served
                n = (req.flags >> 2) & 0x3 if req.flags & SIZE_INDICATED else None
                self._download(req.index, req.subindex, req.data, n)
                self.stats["sdo_download"] += 1
                return download_response(req.index, req.subindex)
            raise _Abort(SdoAbort.COMMAND_UNKNOWN)
        except _Abort as a:
            self.stats[f"sdo_abort:0x{a.code:08X}"] += 1
            return abort_frame(req.index, req.subindex, a.code)

    def _entry(self, index: int, subindex: int) -> OdEntry:
        e = self.od.get(index, subindex)
        if e is None:
            raise _Abort(
                SdoAbort.SUBINDEX_DOES_NOT_EXIST
                if self.od.has_index(index)
                else SdoAbort.OBJECT_DOES_NOT_EXIST
            )
        return e

    def _initiate_upload(self, index: int, subindex: int) -> bytes:
        e = self._entry(index, subindex)
        if not e.readable:
            raise _Abort(SdoAbort.WRITE_ONLY)
        payload = e.data_type.encode(e.value)
        self.stats["sdo_upload"] += 1
        if 1 <= len(payload) <= 4:
            return expedited_upload_response(index, subindex, payload)
        self._upload = _Upload(index, subindex, payload)
        return segmented_upload_response(index, subindex, len(payload))

    def _upload_segment(self, toggle: bool) -> bytes:
        up = self._upload
        if up is None:
            self.stats["sdo_abort:0x05040001"] += 1
            return abort_frame(0, 0, SdoAbort.COMMAND_UNKNOWN)
        if toggle != up.toggle:
            self._upload = None
            self.stats["sdo_abort:0x05030000"] += 1
            return abort_frame(up.index, up.subindex, SdoAbort.TOGGLE_BIT)
        chunk = up.data[up.offset : up.offset + 7]
        up.offset += len(chunk)
        last = up.offset >= len(up.data)
        frame = upload_segment_response(toggle, chunk, last)
        up.toggle = not up.toggle
        if last:
            self._upload = None
        return frame

    def _download(self, index: int, subindex: int, data: bytes, unused: int | None) -> None:
        e = self._entry(index, subindex)
        if not e.writable:
            raise _Abort(SdoAbort.READ_ONLY)
        dt = e.data_type
        if dt.string:
            raise _Abort(SdoAbort.UNSUPPORTED_ACCESS)
        if unused is not None and 4 - unused != dt.size:
            raise _Abort(SdoAbort.LENGTH_MISMATCH)
        value = int(dt.decode(data[: dt.size]))
        if not e.in_range(value):
            raise _Abort(SdoAbort.VALUE_RANGE)
        self._check_write(e, value)
        e.value = value
        if e.index in _TPDO_COM or e.index in _TPDO_MAP:
            self._tpdo_plan = None
        self._after_write(e, value)

    # ---- device rules -----------------------------------------------------------------------------
    def _check_write(self, e: OdEntry, value: int) -> None:
        if e.index == OdIndex.MODES_OF_OPERATION:
            supported = modes_in_bits(int(self.od.value(OdIndex.SUPPORTED_DRIVE_MODES)))
            if value != 0 and value not in supported:
                raise _Abort(SdoAbort.VALUE_RANGE)
        elif e.index in _TPDO_COM:
            self._check_tpdo_com(e, value)
        elif e.index in _TPDO_MAP:
            self._check_tpdo_map(e, value)

    def _check_tpdo_com(self, e: OdEntry, value: int) -> None:
        if e.subindex == 1:  # COB-ID: only 11-bit ids; the id changes only while the PDO is disabled
            old = int(e.value)
            if value & 0x1FFFFFFF > 0x7FF or value & (1 << 29):
                raise _Abort(SdoAbort.VALUE_RANGE)
            both_valid = not old & PDO_COB_ID_INVALID and not value & PDO_COB_ID_INVALID
            if both_valid and old & 0x7FF != value & 0x7FF:
                raise _Abort(SdoAbort.VALUE_RANGE)
        elif e.subindex == 2 and value != 1:  # the emulator's TPDOs are synchronous, every SYNC
            raise _Abort(SdoAbort.VALUE_RANGE)

    def _check_tpdo_map(self, e: OdEntry, value: int) -> None:
        if self.nmt_state() is not NmtState.PRE_OPERATIONAL:
            raise _Abort(SdoAbort.DEVICE_STATE)
        com = int(self.od.value(e.index - 0x200, 1))
        if not com & PDO_COB_ID_INVALID:
            raise _Abort(SdoAbort.DEVICE_STATE)
        count = int(self.od.value(e.index, 0))
        if e.subindex > 0:
            if count != 0:
                raise _Abort(SdoAbort.DEVICE_STATE)
            if value != 0:
                self._mapped(value)
            return
        bits = sum(self._mapped(int(self.od.value(e.index, s))) for s in range(1, value + 1))
        if bits > MAX_PDO_BITS:
            raise _Abort(SdoAbort.PDO_LENGTH_EXCEEDED)

    def _mapped(self, entry: int) -> int:
        """Bits of a mapping entry; abort unless it names a mappable object with its own length."""
        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        obj = self.od.get(index, sub)
        if obj is None:
            raise _Abort(SdoAbort.OBJECT_DOES_NOT_EXIST)
        if not obj.pdo_mappable or obj.data_type.string or bits != 8 * obj.data_type.size:
            raise _Abort(SdoAbort.CANNOT_MAP)
        return bits

    def _after_write(self, e: OdEntry, value: int) -> None:
        if e.index == OdIndex.MODES_OF_OPERATION:
            self.od.set(OdIndex.MODES_OF_OPERATION_DISPLAY, 0, value)
            self.on_mode(value)
        elif e.index == OdIndex.PRODUCER_HEARTBEAT_TIME:
            self.on_heartbeat(value * 1e-3)

    # ---- TPDOs ------------------------------------------------------------------------------------
    def _default_tpdo(self, number: int) -> tuple[int, ...] | None:
        for p in self.default_pdos.tpdos:
            if p.number == number:
                return p.entries
        return None

    def take_tpdo_values(self, frames: dict[int, bytes]) -> None:
        """Store the object values the default TPDO frames (by PDO number, as the codec encoded them)
        carry, so SDO reads and remapped TPDOs see them."""
        for number, data in frames.items():
            entries = self._default_tpdo(number) or ()
            bit = 0
            for entry in entries:
                index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
                e = self.od.get(index, sub)
                if e is not None:
                    e.value = e.data_type.decode(data[bit // 8 : (bit + bits) // 8])
                bit += bits

    def store_tpdo_values(self) -> None:
        """Put the values the last TPDO frames carried into the object dictionary (done lazily)."""
        if self._tpdo_data:
            self.take_tpdo_values(self._tpdo_data)
            self._tpdo_data = {}

    def _plan(self) -> dict[int, tuple[int, tuple[int, ...], bool]]:
        """Per TPDO number: its COB-ID object (0x180x sub 1), its mapping entries (0x1A0x) and whether they
        are the default ones. Kept until an SDO write, set_default or reset touches the objects."""
        if self._tpdo_plan is None:
            plan = {}
            for p in self.default_pdos.tpdos:
                com_index, map_index = 0x1800 + p.number - 1, 0x1A00 + p.number - 1
                if self.od.get(com_index, 1) is None:
                    continue
                count = int(self.od.value(map_index, 0))
                entries = tuple(int(self.od.value(map_index, s)) for s in range(1, count + 1))
                plan[p.number] = (int(self.od.value(com_index, 1)), entries, entries == p.entries)
            self._tpdo_plan = plan
        return self._tpdo_plan

    def passthrough_cobs(self) -> tuple[int, ...]:
        """COB-IDs of TPDO 1, 2, ... up to the first that does not go out as the codec builds it (disabled
        or remapped): a codec frame with the COB-ID at its position here is sent unchanged
        (:meth:`tpdo_frames`' first case, without its dictionaries; the caller then hands the data to
        :meth:`keep_tpdo_data`). Kept with the plan."""
        plan = self._plan()
        if self._passthrough[0] is not plan:
            cobs = []
            for number in range(1, len(plan) + 1):
                entry = plan.get(number)
                if entry is None or not entry[2] or entry[0] & PDO_COB_ID_INVALID:
                    break
                cobs.append(entry[0] & 0x7FF)
            self._passthrough = (plan, tuple(cobs))
        return self._passthrough[1]

    def keep_tpdo_data(self, data: list[bytes]) -> None:
        """The data of TPDO 1, 2, ... as sent unchanged (:meth:`passthrough_cobs`): kept for the object
        dictionary as :meth:`tpdo_frames` keeps it."""
        for i, d in enumerate(data):
            self._tpdo_data[i + 1] = d

    def tpdo_frames(self, frames: dict[int, tuple[int, bytes]]) -> list[tuple[int, bytes]]:
        """The TPDOs to send as (COB-ID, data): ``frames`` maps PDO number -> (default COB-ID, codec bytes).

        A TPDO with its EDS configuration goes out as the codec built it; a disabled one (COB-ID bit 31)
        not; a remapped one is packed from the object values in its current mapping (byte-aligned, the
        values the codec encoded, :meth:`take_tpdo_values`). The values reach the object dictionary when
        something reads them (an SDO request, a remapped TPDO), not on every SYNC.
        """
        self._tpdo_data.update({n: d for n, (_cob, d) in frames.items()})
        plan = self._plan()
        out: list[tuple[int, bytes]] = []
        for number, (cob_default, data) in sorted(frames.items()):
            if number not in plan:
                continue
            cob, entries, default_mapping = plan[number]
            if cob & PDO_COB_ID_INVALID:
                continue
            if default_mapping and cob & 0x7FF == cob_default:
                out.append((cob_default, data))
                continue
            self.store_tpdo_values()
            payload = b""
            for entry in entries:
                e = self.od.get(entry >> 16, (entry >> 8) & 0xFF)
                if e is not None:
                    payload += e.data_type.encode(e.value)
            out.append((cob & 0x7FF, payload))
        return out
