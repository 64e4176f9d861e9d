"""Start-up commissioning of the CANopen nodes by SDO before NMT start (``[service.commissioning]``).

For every drive and cylinder node, while it is PRE-OPERATIONAL: read the identity (0x1018) and compare
vendor id, product code and revision with the node kind's EDS; check (or write) the PDO communication and
mapping objects against the layouts the DBC files give the PDO frames; set the producer heartbeat time
(0x1017) from ``[can]``; write the configured mode of operation (0x6060) and read it back from 0x6061.
Any mismatch, refused write or missing answer raises :class:`CommissioningError` naming the node, the
object and both values: the gateway does not start.

The SDO client is the project's own (expedited transfers, segmented upload; ``hil_gateway.can.sdo``) on the
gateway's ``BusSet``; frames that arrive meanwhile (boot-ups, heartbeats) go to ``on_frame``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hil_gateway.can.buses import BusSet
from hil_gateway.can.cia402 import (
    PDO_COB_ID_INVALID,
    ModeOfOperation,
    OdIndex,
    rpdo_id,
    sdo_rx_id,
    sdo_tx_id,
    tpdo_id,
)
from hil_gateway.can.eds import (
    CYLINDER_EDS,
    CYLINDER_PDOS,
    DRIVE_EDS,
    DRIVE_PDOS,
    EdsError,
    NodePdos,
    eds_dir,
    read_eds,
)
from hil_gateway.can.sdo import (
    SCS_INITIATE_DOWNLOAD,
    SCS_UPLOAD_SEGMENT,
    SIZE_INDICATED,
    TOGGLE,
    abort_text,
    expedited_download_request,
    parse_response,
    upload_request,
    upload_segment_request,
)
from hil_gateway.errors import ConfigError, HilError
from hil_gateway.tomlconf import Checks

PDO_MAPPING_CHOICES = ("check", "write", "off")
POLL_S = 0.01  # wait for one frame before pumping again, s


class CommissioningError(HilError):
    """A node that does not answer, is not the configured device, or refuses its configuration."""


class CommissioningConfigError(ConfigError):
    """Invalid ``[service.commissioning]`` value."""


@dataclass(frozen=True)
class CommissioningConfig:
    """The ``[service.commissioning]`` table.

    Attributes:
        enabled: commission the nodes by SDO before the first NMT start (default off: the emulator's
            nodes come up as configured; on for a real robot).
        drive_eds, cylinder_eds: EDS files of the drive and cylinder nodes ("" = the shipped
            ``eds/wheel_drive.eds`` / ``eds/cylinder.eds``); a relative path is relative to the working
            directory.
        check_revision: compare the revision number too (vendor id and product code always).
        drive_mode, cylinder_mode: mode of operation written to 0x6060 (CiA 402: 10 = cyclic synchronous
            torque, 8 = cyclic synchronous position: the modes the gateway's frames assume).
        pdo_mapping: "check" (the PDO COB-IDs and mappings must be the DBC layouts), "write" (program the
            TPDO and RPDO mappings that differ, CiA 301 procedure, then check), "off".
        heartbeat: write the producer heartbeat time (0x1017) from ``[can] heartbeat_period_s``.
        sdo_timeout_s: longest wait for one SDO answer, s.
    """

    enabled: bool = False
    drive_eds: str = ""
    cylinder_eds: str = ""
    check_revision: bool = True
    drive_mode: int = ModeOfOperation.CYCLIC_SYNC_TORQUE
    cylinder_mode: int = ModeOfOperation.CYCLIC_SYNC_POSITION
    pdo_mapping: str = "check"
    heartbeat: bool = True
    sdo_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        c = Checks("service.commissioning", error=CommissioningConfigError)
        c.check_flag("enabled", self.enabled)
        c.check_flag("check_revision", self.check_revision)
        c.check_flag("heartbeat", self.heartbeat)
        c.check_integer("drive_mode", self.drive_mode, ge=-128, le=127)
        c.check_integer("cylinder_mode", self.cylinder_mode, ge=-128, le=127)
        c.check_choice("pdo_mapping", self.pdo_mapping, PDO_MAPPING_CHOICES)
        c.check_number("sdo_timeout_s", self.sdo_timeout_s, gt=0.0, le=60.0)


@dataclass(frozen=True)
class NodeReport:
    """What commissioning found and set on one node."""

    node_id: int
    name: str
    vendor_id: int
    product_code: int
    revision: int
    serial: int
    mode: int

    def line(self) -> str:
        return (
            f"node {self.node_id} ({self.name}): vendor 0x{self.vendor_id:08X} "
            f"product 0x{self.product_code:08X} revision 0x{self.revision:08X} "
            f"serial {self.serial}, mode {self.mode}"
        )


@dataclass
class SdoClient:
    """Blocking SDO client over a ``BusSet`` (expedited upload / download, segmented upload).

    ``pump`` is called after each request (an in-process emulator handles it); frames that are not the
    awaited answer go to ``on_frame``.
    """

    buses: BusSet
    timeout_s: float
    pump: Callable[[], None] = lambda: None
    on_frame: Callable[[str, can.Message], Any] = lambda bus, msg: None
    names: dict[int, str] = field(default_factory=dict)  # node id -> what the errors call it
    transfers: int = 0

    def who(self, node: int) -> str:
        """``node 17 (cylinder L1C1)``, or ``node 17`` without a name."""
        return f"node {node} ({self.names[node]})" if node in self.names else f"node {node}"

    def _exchange(self, bus: str, node: int, request: bytes, what: str) -> Any:
        self.buses.send(bus, can.Message(arbitration_id=sdo_rx_id(node), data=request, is_extended_id=False))
        self.transfers += 1
        self.pump()
        deadline = time.monotonic() + self.timeout_s
        while (left := deadline - time.monotonic()) > 0:
            item = self.buses.recv(min(left, POLL_S))
            if item is None:
                self.pump()  # an in-process plant may not have seen the request yet
                continue
            got_bus, msg = item
            if not msg.is_extended_id and msg.arbitration_id == sdo_tx_id(node):
                resp = parse_response(bytes(msg.data))
                if resp is not None:
                    return resp
            self.on_frame(got_bus, msg)
        raise CommissioningError(f"{self.who(node)}: no SDO answer to {what} within {self.timeout_s:g} s")

    def upload(self, bus: str, node: int, index: int, subindex: int = 0) -> bytes:
        """The value of ``index:subindex`` (CommissioningError on abort or no answer)."""
        what = f"a read of 0x{index:04X} sub {subindex}"
        r = self._exchange(bus, node, upload_request(index, subindex), what)
        if r.abort_code is not None:
            raise CommissioningError(f"{self.who(node)}: {what} aborted: {abort_text(r.abort_code)}")
        value = r.expedited_value()
        if value is not None:
            return value
        size = int.from_bytes(r.data, "little") if r.flags & SIZE_INDICATED else None
        out, toggle = b"", False
        while True:
            s = self._exchange(bus, node, upload_segment_request(toggle), what)
            if s.abort_code is not None:
                raise CommissioningError(f"{self.who(node)}: {what} aborted: {abort_text(s.abort_code)}")
            if s.scs != SCS_UPLOAD_SEGMENT or bool(s.flags & TOGGLE) != toggle:
                raise CommissioningError(f"{self.who(node)}: {what}: bad segment answer")
            n_unused = (s.flags >> 1) & 0x7
            out += s.segment[: 7 - n_unused]
            if s.flags & 0x01:
                return out if size is None else out[:size]
            toggle = not toggle

    def upload_int(self, bus: str, node: int, index: int, subindex: int = 0, signed: bool = False) -> int:
        return int.from_bytes(self.upload(bus, node, index, subindex), "little", signed=signed)

    def download(self, bus: str, node: int, index: int, subindex: int, value: bytes) -> None:
        """Write ``value`` (1..4 bytes) to ``index:subindex`` (CommissioningError on abort or no answer)."""
        what = f"a write of 0x{value[::-1].hex().upper()} to 0x{index:04X} sub {subindex}"
        r = self._exchange(bus, node, expedited_download_request(index, subindex, value), what)
        if r.abort_code is not None:
            raise CommissioningError(f"{self.who(node)}: {what} refused: {abort_text(r.abort_code)}")
        if r.scs != SCS_INITIATE_DOWNLOAD:
            raise CommissioningError(f"{self.who(node)}: {what}: unexpected answer 0x{r.scs:X}")


@dataclass(frozen=True)
class _Kind:
    label: str
    eds: Path
    pdos: NodePdos
    mode: int
    bus: str
    heartbeat_ms: int

    @classmethod
    def of(cls, label: str, eds: str, default_eds: str, pdos: NodePdos, mode: int, nodes: Any) -> _Kind:
        """``eds``: the configured EDS file ('' for the shipped ``default_eds``); ``nodes``: the [can]
        settings of the node kind (bus, heartbeat period)."""
        eds_path = Path(eds) if eds else eds_dir() / default_eds
        return cls(label, eds_path, pdos, mode, nodes.bus, round(nodes.heartbeat_period_s * 1e3))


def commission(
    can_cfg: Any,
    config: CommissioningConfig,
    buses: BusSet,
    pump: Callable[[], None] = lambda: None,
    on_frame: Callable[[str, can.Message], Any] = lambda bus, msg: None,
) -> list[NodeReport]:
    """Commission every drive and cylinder node of ``can_cfg`` (see the module docstring).

    Returns one report per node; raises CommissioningError at the first node that does not match.
    """
    client = SdoClient(buses, config.sdo_timeout_s, pump, on_frame)
    kinds = (
        _Kind.of("drive", config.drive_eds, DRIVE_EDS, DRIVE_PDOS, config.drive_mode, can_cfg.drives),
        _Kind.of(
            "cylinder",
            config.cylinder_eds,
            CYLINDER_EDS,
            CYLINDER_PDOS,
            config.cylinder_mode,
            can_cfg.cylinders,
        ),
    )
    nodes: list[tuple[_Kind, int, str]] = [
        (kinds[0], n, f"drive W{w + 1}") for w, n in enumerate(can_cfg.drives.nodes)
    ]
    nodes += [
        (kinds[1], n, f"cylinder L{li + 1}C{ci + 1}")
        for li, leg in enumerate(can_cfg.cylinders.nodes)
        for ci, n in enumerate(leg)
    ]
    client.names = {node: name for _kind, node, name in nodes}
    return [_commission_node(client, kind, node, name, config) for kind, node, name in nodes]


def _commission_node(
    client: SdoClient, kind: _Kind, node: int, name: str, cfg: CommissioningConfig
) -> NodeReport:
    try:
        od = read_eds(kind.eds, node)
    except EdsError as exc:
        raise CommissioningError(f"{kind.label} EDS: {exc}") from None
    who = client.who(node)
    bus = kind.bus
    got = [client.upload_int(bus, node, OdIndex.IDENTITY, s) for s in (1, 2, 3, 4)]
    want = [int(od.value(OdIndex.IDENTITY, s)) for s in (1, 2, 3)]
    names = ("vendor id", "product code", "revision")
    checked = 3 if cfg.check_revision else 2
    for label, g, w in list(zip(names, got, want, strict=False))[:checked]:
        if g != w:
            raise CommissioningError(
                f"{who}: identity 0x1018 {label} is 0x{g:08X}, the EDS {kind.eds.name} says 0x{w:08X}: "
                "not the configured device (wrong node id, or another device's EDS)"
            )
    if cfg.pdo_mapping != "off":
        _check_pdos(client, bus, node, who, kind.pdos, write=cfg.pdo_mapping == "write")
    if cfg.heartbeat:
        client.download(
            bus, node, OdIndex.PRODUCER_HEARTBEAT_TIME, 0, kind.heartbeat_ms.to_bytes(2, "little")
        )
    client.download(bus, node, OdIndex.MODES_OF_OPERATION, 0, kind.mode.to_bytes(1, "little", signed=True))
    shown = client.upload_int(bus, node, OdIndex.MODES_OF_OPERATION_DISPLAY, 0, signed=True)
    if shown != kind.mode:
        raise CommissioningError(f"{who}: mode of operation {kind.mode} written, 0x6061 shows {shown}")
    return NodeReport(node, name, got[0], got[1], got[2], got[3], shown)


def _check_pdos(client: SdoClient, bus: str, node: int, who: str, pdos: NodePdos, write: bool) -> None:
    for receive, layouts in ((True, pdos.rpdos), (False, pdos.tpdos)):
        for p in layouts:
            kind = "RPDO" if receive else "TPDO"
            com = (0x1400 if receive else 0x1800) + p.number - 1
            mapping = (0x1600 if receive else 0x1A00) + p.number - 1
            cob_want = (rpdo_id if receive else tpdo_id)(node, p.number)
            cob = client.upload_int(bus, node, com, 1)
            entries = _read_mapping(client, bus, node, mapping)
            if write and (entries != p.entries or cob & 0x7FF != cob_want or cob & PDO_COB_ID_INVALID):
                client.download(bus, node, com, 1, (cob_want | PDO_COB_ID_INVALID).to_bytes(4, "little"))
                client.download(bus, node, mapping, 0, b"\x00")
                for s, e in enumerate(p.entries, start=1):
                    client.download(bus, node, mapping, s, e.to_bytes(4, "little"))
                client.download(bus, node, mapping, 0, bytes([len(p.entries)]))
                client.download(bus, node, com, 1, cob_want.to_bytes(4, "little"))
                cob = client.upload_int(bus, node, com, 1)
                entries = _read_mapping(client, bus, node, mapping)
            if cob & PDO_COB_ID_INVALID or cob & 0x7FF != cob_want:
                raise CommissioningError(
                    f"{who}: {kind}{p.number} COB-ID (0x{com:04X} sub 1) is 0x{cob:08X}, the DBC frame is "
                    f"0x{cob_want:03X} (valid)"
                )
            if entries != p.entries:
                raise CommissioningError(
                    f"{who}: {kind}{p.number} mapping (0x{mapping:04X}) is "
                    f"[{', '.join(f'0x{e:08X}' for e in entries)}], the DBC layout is "
                    f"[{', '.join(f'0x{e:08X}' for e in p.entries)}]"
                )


def _read_mapping(client: SdoClient, bus: str, node: int, mapping: int) -> tuple[int, ...]:
    n = client.upload_int(bus, node, mapping, 0)
    return tuple(client.upload_int(bus, node, mapping, s) for s in range(1, n + 1))
