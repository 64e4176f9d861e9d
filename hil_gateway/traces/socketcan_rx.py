"""Receive SocketCAN frames with the kernel's receive time stamp and its drop counter (``SO_RXQ_OVFL``).

python-can's socketcan bus does not ask for ``SO_RXQ_OVFL``, so a recorder on it cannot know how many
frames the kernel dropped because its receive queue was full (``candump -d`` reports them). This reader
opens one raw CAN socket per interface as candump does: ``SO_TIMESTAMPNS`` (receive time, ns),
``SO_RXQ_OVFL`` (every ``recvmsg`` carries the socket's drop count since it was opened), CAN FD frames
accepted, an optional larger ``SO_RCVBUF``. Frames dropped after the last frame that was queued are not
reported by ``SO_RXQ_OVFL`` until another frame arrives; :meth:`SocketcanReader.poll_drops` reads the same
counter (``sk_drops``) directly with ``SO_MEMINFO``. Linux only.
"""

from __future__ import annotations

import select
import socket
import struct
from collections.abc import Sequence

import can

SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # include/uapi/asm-generic/socket.h
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
SO_MEMINFO = getattr(socket, "SO_MEMINFO", 55)  # Linux >= 4.12: u32 sk_meminfo[], drops at index 8
SK_MEMINFO_VARS, SK_MEMINFO_DROPS = 9, 8
CAN_RAW = getattr(socket, "CAN_RAW", 1)
SOL_CAN_RAW = getattr(socket, "SOL_CAN_RAW", 101)
CAN_RAW_FD_FRAMES = getattr(socket, "CAN_RAW_FD_FRAMES", 5)
CAN_MTU, CANFD_MTU = 16, 72
CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
CANFD_BRS, CANFD_ESI = 0x01, 0x02
_TIMESPEC = struct.Struct("@ll")
_U32 = struct.Struct("@I")
_HEAD = struct.Struct("=IBB2x")  # can_id, len, flags (CAN FD) / pad, res0, len8_dlc
_ANC = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_U32.size)


def parse_frame(cf: bytes, channel: str, timestamp: float) -> can.Message:
    """A ``struct can_frame`` / ``canfd_frame`` as a python-can Message."""
    can_id, length, flags = _HEAD.unpack_from(cf)
    is_fd = len(cf) == CANFD_MTU
    ext = bool(can_id & CAN_EFF_FLAG)
    return can.Message(
        timestamp=timestamp,
        arbitration_id=can_id & (0x1FFFFFFF if ext else 0x7FF),
        is_extended_id=ext,
        is_remote_frame=bool(can_id & CAN_RTR_FLAG),
        is_error_frame=bool(can_id & CAN_ERR_FLAG),
        is_fd=is_fd,
        bitrate_switch=is_fd and bool(flags & CANFD_BRS),
        error_state_indicator=is_fd and bool(flags & CANFD_ESI),
        dlc=length,
        data=cf[8 : 8 + length],
        channel=channel,
    )


def socket_drops(sock: socket.socket) -> int | None:
    """Frames the kernel dropped on ``sock`` since it was opened (``SO_MEMINFO`` ``sk_drops``: its receive
    queue was full); None on a kernel without SO_MEMINFO."""
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * SK_MEMINFO_VARS)
    except OSError:
        return None
    if len(raw) < 4 * SK_MEMINFO_VARS:
        return None
    return int(struct.unpack_from(f"@{SK_MEMINFO_VARS}I", raw)[SK_MEMINFO_DROPS])


class SocketcanReader:
    """Raw CAN sockets on ``channels`` (``vcan0``, ``can1``); :meth:`read` returns what has arrived.

    Args:
        channels: interface names.
        rcvbuf_bytes: ``SO_RCVBUF`` to ask for, bytes (the kernel doubles it and caps it at
            ``net.core.rmem_max``); None keeps the default (``net.core.rmem_default``).

    ``dropped[channel]`` is the kernel's count of frames dropped on that socket since it was opened, as
    the latest received frame reported it (frames dropped after the last received one are seen with the
    next one). Raises OSError when an interface does not exist.
    """

    def __init__(self, channels: Sequence[str], rcvbuf_bytes: int | None = None) -> None:
        self.channels = list(channels)
        self.dropped: dict[str, int] = dict.fromkeys(self.channels, 0)
        self._socks: list[tuple[socket.socket, str]] = []
        try:
            for ch in self.channels:
                s = socket.socket(socket.PF_CAN, socket.SOCK_RAW, CAN_RAW)
                self._socks.append((s, ch))
                s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                s.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
                try:
                    s.setsockopt(SOL_CAN_RAW, CAN_RAW_FD_FRAMES, 1)
                except OSError:  # a kernel without CAN FD: classic frames only
                    pass
                if rcvbuf_bytes:
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf_bytes))
                s.bind((ch,))
                s.setblocking(False)
        except OSError:
            self.close()
            raise
        self._by_fd = {s.fileno(): (s, ch) for s, ch in self._socks}

    @property
    def total_dropped(self) -> int:
        return sum(self.dropped.values())

    def poll_drops(self) -> int:
        """Read each socket's drop counter now (``SO_MEMINFO``; kernels without it: the ``SO_RXQ_OVFL``
        values seen so far stay); returns the total."""
        for s, ch in self._socks:
            drops = socket_drops(s)
            if drops is not None:
                self.dropped[ch] = max(self.dropped[ch], drops)
        return self.total_dropped

    def rcvbuf_bytes(self) -> dict[str, int]:
        """The receive buffer each socket got, bytes (as the kernel reports it)."""
        return {ch: s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) for s, ch in self._socks}

    def _drain(self, s: socket.socket, ch: str, out: list[can.Message], limit: int) -> None:
        while len(out) < limit:
            try:
                cf, anc, _flags, _addr = s.recvmsg(CANFD_MTU, _ANC)
            except BlockingIOError:
                return
            stamp = 0.0
            for level, kind, data in anc:
                if level != socket.SOL_SOCKET:
                    continue
                if kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(data)
                    stamp = sec + nsec * 1e-9
                elif kind == SO_RXQ_OVFL and len(data) >= _U32.size:
                    self.dropped[ch] = _U32.unpack_from(data)[0]
            if len(cf) in (CAN_MTU, CANFD_MTU):
                out.append(parse_frame(cf, ch, stamp))

    def read(self, timeout_s: float, limit: int = 4096) -> list[can.Message]:
        """Frames that arrived on any channel (waits up to ``timeout_s`` for the first), at most ``limit``;
        per channel in arrival order (the caller may sort by time stamp across channels)."""
        if not self._socks:
            return []
        ready, _, _ = select.select(list(self._by_fd), [], [], max(0.0, timeout_s))
        out: list[can.Message] = []
        for fd in ready:
            s, ch = self._by_fd[fd]
            self._drain(s, ch, out, limit)
        return out

    def close(self) -> None:
        for s, _ch in self._socks:
            s.close()
        self._socks = []
        self._by_fd = {}

    def __enter__(self) -> SocketcanReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
