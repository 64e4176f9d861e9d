"""Put a recorded trace back on one or two buses with its original timing, as ``canplayer`` does.

Frame k is sent at the absolute deadline ``t_start + (ts_k - ts_0) / speed`` on the monotonic clock
(no drift accumulates from sleep overshoot: every deadline is computed from the start, not from the
previous frame). After each sleep every frame that is due is sent back to back (a burst of a control
cycle goes out together, as canplayer sends all frames up to "now"); frames are read and prepared in
blocks ahead of their deadlines, not between the sends of a burst. On ``socketcan`` a frame is prepared
as the kernel's ``struct can_frame`` once and written to the bus's socket directly (no per-frame
Message copy or select). A frame whose deadline has already passed is sent at once; ``late_max_s``
reports the worst lateness.
"""

from __future__ import annotations

import errno
import itertools
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import can
from can.interfaces.socketcan.socketcan import SocketcanBus, build_can_frame
from can.util import channel2int

from hil_gateway.can.cia402 import COB_NMT, COB_SYNC, emcy_id, heartbeat_id, rpdo_id, tpdo_id
from hil_gateway.traces.progress import Progress

SEND_TIMEOUT_S = 0.1  # a full transmit queue gets this long to drain before the frame counts as refused, s
READ_AHEAD = 256  # frames read and prepared ahead of the one being sent
IDLE_READ_S = 0.002  # with at least this long to the next deadline, read ahead while waiting, s


@dataclass
class PlayStats:
    """What a replay did.

    Attributes:
        sent: frames put on a bus.
        filtered: frames skipped by the id/device filter.
        unrouted: frames from a recorded channel that no target bus takes.
        not_sendable: error frames in the trace (cannot be transmitted).
        send_errors: frames the bus refused (counted per exception text).
        late_max_s: largest lateness of a send against its deadline, s.
        duration_s: wall time of the replay, s.
    """

    sent: int = 0
    filtered: int = 0
    unrouted: int = 0
    not_sendable: int = 0
    send_errors: dict[str, int] = field(default_factory=dict)
    late_max_s: float = 0.0
    duration_s: float = 0.0


def same_channel(recorded: object, name: str) -> bool:
    """True when a trace's channel (``can0``, or a number as BLF/ASC store it: 0 for can0) is ``name``."""
    if recorded is None:
        return False
    if str(recorded) == name:
        return True
    a, b = channel2int(recorded), channel2int(name)  # type: ignore[arg-type]
    return a is not None and a == b


class Router:
    """Chooses the target bus of each frame from ``(recorded channel or None, bus)`` routes.

    A route with recorded channel None takes every frame not taken by a named route.
    """

    def __init__(self, routes: Sequence[tuple[str | None, can.BusABC]]) -> None:
        self.routes = list(routes)
        self._cache: dict[object, can.BusABC | None] = {}

    def __call__(self, msg: can.Message) -> can.BusABC | None:
        key = msg.channel
        if key not in self._cache:
            target = None
            for recorded, bus in self.routes:
                if recorded is not None and same_channel(key, recorded):
                    target = bus
                    break
            if target is None:
                target = next((bus for recorded, bus in self.routes if recorded is None), None)
            self._cache[key] = target
        return self._cache[key]


def parse_id_filter(text: str) -> set[int]:
    """``0x181,0x201-0x204,384`` -> set of CAN ids. Raises ValueError on a bad item."""
    ids: set[int] = set()
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if "-" in item:
            lo, hi = (int(x, 0) for x in item.split("-", 1))
            if hi < lo:
                raise ValueError(f"id range {item!r} runs backwards")
            ids.update(range(lo, hi + 1))
        else:
            ids.add(int(item, 0))
    for can_id in ids:
        if not 0 <= can_id <= 0x1FFFFFFF:
            raise ValueError(f"CAN id {can_id:#x} out of range")
    return ids


def _copy_for_send(msg: can.Message) -> can.Message:
    return can.Message(
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
        dlc=msg.dlc,
        data=msg.data,
    )


class _Sender:
    """Sends prepared frames on one bus: raw ``struct can_frame`` bytes on socketcan, Messages elsewhere."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        sock = getattr(bus, "socket", None) if isinstance(bus, SocketcanBus) else None
        self.sock = sock

    def prepare(self, msg: can.Message) -> object:
        out = _copy_for_send(msg)
        return build_can_frame(out) if self.sock is not None else out

    def send(self, item: object, clock: Callable[[], float], sleep: Callable[[float], None]) -> None:
        if self.sock is None:
            self.bus.send(item, timeout=SEND_TIMEOUT_S)  # type: ignore[arg-type]
            return
        end = None
        while True:
            try:
                self.sock.send(item)  # type: ignore[arg-type]
                return
            except OSError as exc:  # a full transmit queue: wait for it to drain, as python-can does
                if exc.errno not in (errno.ENOBUFS, errno.EAGAIN):
                    raise can.CanOperationError(f"Failed to transmit: {exc.strerror}", exc.errno) from exc
                now = clock()
                end = now + SEND_TIMEOUT_S if end is None else end
                if now >= end:
                    raise can.CanOperationError("Failed to transmit: transmit queue full", exc.errno) from exc
                sleep(0.0002)


@dataclass
class _Due:
    offset_s: float  # recorded time since the first sent frame, s (before the speed factor)
    sender: _Sender
    item: object


def play(
    messages: Iterable[can.Message],
    route: Callable[[can.Message], can.BusABC | None],
    speed: float = 1.0,
    keep: Callable[[can.Message], bool] | None = None,
    timing: bool = True,
    gap_s: float = 0.0,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    progress: Progress | None = None,
    should_stop: Callable[[], bool] = lambda: False,
) -> PlayStats:
    """Send ``messages`` to the buses ``route`` picks, at their recorded time offsets divided by ``speed``.

    Args:
        timing: False ignores timestamps and sends back to back with ``gap_s`` between frames (s).
        keep: filter; frames for which it returns False are skipped (their time still passes).
        should_stop: polled before each burst of due frames (Ctrl-C handling).
    """
    if speed <= 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    stats = PlayStats()
    senders: dict[int, _Sender] = {}
    source: Iterator[can.Message] = iter(messages)
    queue: deque[_Due] = deque()
    exhausted = False
    ts0: float | None = None
    n_scheduled = 0

    def read_ahead(limit: int) -> None:
        """Read and prepare up to ``limit`` more frames that will be sent."""
        nonlocal exhausted, ts0, n_scheduled
        consumed = 0
        for msg in itertools.islice(source, limit):
            consumed += 1
            if progress is not None:
                progress.update()
            if msg.is_error_frame:
                stats.not_sendable += 1
                continue
            if keep is not None and not keep(msg):
                stats.filtered += 1
                continue
            bus = route(msg)
            if bus is None:
                stats.unrouted += 1
                continue
            sender = senders.get(id(bus))
            if sender is None:
                sender = senders[id(bus)] = _Sender(bus)
            if ts0 is None:
                ts0 = msg.timestamp
            offset = (msg.timestamp - ts0) / speed if timing else n_scheduled * gap_s
            n_scheduled += 1
            queue.append(_Due(offset, sender, sender.prepare(msg)))
        if consumed < limit:
            exhausted = True

    t_begin = clock()
    read_ahead(READ_AHEAD)  # the time line starts at the first frame sent, after its first block is read
    t_start = clock()
    while queue and not should_stop():
        now = clock()
        wait = t_start + queue[0].offset_s - now
        if wait > 0:
            if wait > IDLE_READ_S and not exhausted and len(queue) < READ_AHEAD:
                read_ahead(READ_AHEAD - len(queue))  # use the idle time; the next deadline still stands
                continue
            sleep(wait)
            now = clock()
        # every frame that is due now goes out back to back
        while queue:
            due = queue[0]
            deadline = t_start + due.offset_s
            if deadline > now:
                break
            queue.popleft()
            stats.late_max_s = max(stats.late_max_s, now - deadline)
            try:
                due.sender.send(due.item, clock, sleep)
                stats.sent += 1
            except (can.CanError, OSError) as exc:
                reason = f"{type(exc).__name__}: {exc}"
                stats.send_errors[reason] = stats.send_errors.get(reason, 0) + 1
            now = clock()
        if not queue and not exhausted:
            read_ahead(READ_AHEAD)
    stats.duration_s = clock() - t_begin
    return stats


class DeviceOfFrame:
    """Which device a frame belongs to, from the configured node ids (no decoding, so fast-packet pieces
    are recognised too): ``drive1``..``drive4``, ``leg1.cyl1``..``leg4.cyl6``, ``ins``, ``gateway``
    (SYNC, NMT, status), or None for an id nothing is configured for.
    """

    def __init__(self, can_cfg) -> None:
        self._std: dict[int, str] = {
            COB_NMT: "gateway",
            COB_SYNC: "gateway",
            can_cfg.gateway.status_id: "gateway",
        }
        nodes = {f"drive{i + 1}": n for i, n in enumerate(can_cfg.drives.nodes)}
        for li, leg in enumerate(can_cfg.cylinders.nodes):
            for ci, n in enumerate(leg):
                nodes[f"leg{li + 1}.cyl{ci + 1}"] = n
        for dev, n in nodes.items():
            for cob in (emcy_id(n), tpdo_id(n, 1), rpdo_id(n, 1), tpdo_id(n, 2), heartbeat_id(n)):
                self._std[cob] = dev
        self._ins_sa = can_cfg.ins.source_address

    def __call__(self, msg: can.Message) -> str | None:
        if msg.is_extended_id:
            return "ins" if (msg.arbitration_id & 0xFF) == self._ins_sa else None
        return self._std.get(msg.arbitration_id)


def device_filter(devices: Sequence[str], device_of: Callable[[can.Message], str | None]):
    """Predicate keeping frames whose device matches one of ``devices`` (shell wildcards: ``leg2.*``)."""
    from fnmatch import fnmatchcase

    def keep(msg: can.Message) -> bool:
        dev = device_of(msg)
        return dev is not None and any(fnmatchcase(dev, pattern) for pattern in devices)

    return keep
