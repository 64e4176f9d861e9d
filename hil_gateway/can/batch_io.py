"""Batched SocketCAN I/O: many frames per system call (Linux ``sendmmsg`` / ``recvmmsg`` through ctypes).

python-can's SocketCAN bus makes two system calls per frame each way (``select`` then ``send``; ``select``
then ``recvmsg``). A control period moves 70+ frames, so that is about 300 system calls a period between
gateway and plant; in User-Mode Linux, where a system call costs about 0.1 ms, that alone is more than the
20 ms period (README "Performance"). ``SocketcanBatch`` sends a list of frames with one ``sendmmsg`` and
drains every frame waiting on the socket with one ``recvmmsg``; a caller that asks for one frame at a
time gets them from the drained batch without a system call. Frames are packed and parsed with
python-can's own SocketCAN helpers, kernel receive timestamps (``SO_TIMESTAMPNS``, which python-can
enables on the socket) are kept, and the socket's filters and options stay python-can's.

``batch_io_for(bus)`` returns None where this does not apply (not a SocketCAN bus, not Linux, no libc):
the caller then uses the bus as it is.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import functools
import select
import socket
import struct
import time
from collections import deque
from typing import Any

import can

try:  # python-can's SocketCAN frame layout (importable on any OS; the bus itself only opens on Linux)
    from can.interfaces.socketcan.socketcan import build_can_frame, dissect_can_frame
except ImportError:  # pragma: no cover - python-can without its socketcan module
    build_can_frame = dissect_can_frame = None

BATCH_FRAMES = 128  # frames one recvmmsg reads at most
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux <asm-generic/socket.h>
CANFD_MTU = 72  # bytes of a struct canfd_frame; a classic struct can_frame is 16
SO_TIMESTAMPNS = 35
MSG_DONTWAIT = 0x40
SEND_RETRY_S = 0.005  # a full transmit queue: wait this long for room before counting the rest as failed
IO_TIMING_EVERY = 8  # one drain / send in this many is timed for ``io_s`` (the first always)
_CMSG_SPACE = 32  # cmsghdr (16) + struct timespec (16), 64-bit Linux
_CMSG = struct.Struct("@QiiqQ")  # cmsg_len, cmsg_level, cmsg_type, tv_sec, tv_nsec


class _IoVec(ctypes.Structure):
    _fields_ = [("base", ctypes.c_void_p), ("len", ctypes.c_size_t)]


class _MsgHdr(ctypes.Structure):
    _fields_ = [
        ("name", ctypes.c_void_p),
        ("namelen", ctypes.c_uint32),
        ("iov", ctypes.POINTER(_IoVec)),
        ("iovlen", ctypes.c_size_t),
        ("control", ctypes.c_void_p),
        ("controllen", ctypes.c_size_t),
        ("flags", ctypes.c_int),
    ]


class _MMsgHdr(ctypes.Structure):
    _fields_ = [("hdr", _MsgHdr), ("len", ctypes.c_uint)]


@functools.cache
def _libc() -> Any:
    """The C library with sendmmsg / recvmmsg declared (None if it cannot be loaded); loaded once."""
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        lib = ctypes.CDLL(name, use_errno=True)
        lib.sendmmsg.argtypes = [ctypes.c_int, ctypes.POINTER(_MMsgHdr), ctypes.c_uint, ctypes.c_int]
        lib.recvmmsg.argtypes = [
            ctypes.c_int,
            ctypes.POINTER(_MMsgHdr),
            ctypes.c_uint,
            ctypes.c_int,
            ctypes.c_void_p,
        ]
    except (OSError, AttributeError):
        return None
    return lib


class SocketcanBatch:
    """Batched send and receive on one python-can SocketCAN bus's socket (see the module docstring).

    Counters: ``syscalls`` (system calls made), ``frames_in`` / ``frames_out``, and ``io_s``: wall time,
    s, spent draining and sending (the system calls and the frames' packing; not the waits for a frame).
    ``io_s`` is sampled: one call in ``IO_TIMING_EVERY`` is timed and the mean scaled by the number of
    calls, because each clock read is a system call in User-Mode Linux (~80 us on 2026-12-25: timing every
    call cost more than the frames' own system calls).
    """

    def __init__(self, bus: can.BusABC, libc: Any) -> None:
        self.bus = bus
        self.sock: socket.socket = bus.socket  # type: ignore[attr-defined]
        self.fd = self.sock.fileno()
        self.channel = getattr(bus, "channel", None) or getattr(bus, "channel_info", "")
        self._libc = libc
        self._rx: deque[can.Message] = deque()
        self._rx_bufs = ctypes.create_string_buffer(BATCH_FRAMES * CANFD_MTU)
        self._rx_ctrl = ctypes.create_string_buffer(BATCH_FRAMES * _CMSG_SPACE)
        self._rx_iov = (_IoVec * BATCH_FRAMES)()
        self._rx_hdrs = (_MMsgHdr * BATCH_FRAMES)()
        base, cbase = ctypes.addressof(self._rx_bufs), ctypes.addressof(self._rx_ctrl)
        for i in range(BATCH_FRAMES):
            self._rx_iov[i].base, self._rx_iov[i].len = base + i * CANFD_MTU, CANFD_MTU
            h = self._rx_hdrs[i].hdr
            h.iov, h.iovlen = ctypes.pointer(self._rx_iov[i]), 1
            h.control, h.controllen = cbase + i * _CMSG_SPACE, _CMSG_SPACE
        self._rx_used = 0  # headers the last recvmmsg filled (their controllen / flags to restore)
        self.syscalls = 0
        self.frames_in = 0
        self.frames_out = 0
        self._io_calls = 0  # drains and sends
        self._io_timed = 0  # of them timed
        self._io_timed_s = 0.0

    @property
    def io_s(self) -> float:
        """Wall time spent in drains and sends, s (estimated from the timed sample of the calls)."""
        return self._io_timed_s * self._io_calls / self._io_timed if self._io_timed else 0.0

    def _timed(self, call: Any, *args: Any) -> Any:
        """``call(*args)``, timed for ``io_s`` if it is one of every ``IO_TIMING_EVERY``th calls."""
        self._io_calls += 1
        if (self._io_calls - 1) % IO_TIMING_EVERY:
            return call(*args)
        t0 = time.perf_counter()
        try:
            return call(*args)
        finally:
            self._io_timed_s += time.perf_counter() - t0
            self._io_timed += 1

    # ---- receive ----------------------------------------------------------------------------------
    def set_receive_buffer(self, size_bytes: int) -> int:
        """Ask for a socket receive buffer of ``size_bytes`` (SO_RCVBUFFORCE, which needs CAP_NET_ADMIN,
        else SO_RCVBUF, capped by net.core.rmem_max); the size the kernel set, bytes (it doubles the
        request for its bookkeeping)."""
        for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, opt, int(size_bytes))
                break
            except OSError:
                continue
        return int(self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))

    @property
    def pending(self) -> int:
        """Frames drained from the socket and not yet taken by ``recv``."""
        return len(self._rx)

    def recv(self, timeout_s: float | None) -> can.Message | None:
        """The next frame: from the drained batch, else wait up to ``timeout_s`` (None: for ever) and drain
        the socket. CanOperationError when the socket fails (as python-can's ``recv``)."""
        if self._rx:
            return self._rx.popleft()
        if timeout_s is None or timeout_s > 0.0:
            try:
                ready, _, _ = select.select([self.sock], [], [], timeout_s)
            except OSError as exc:
                raise can.CanOperationError(f"Failed to receive: {exc.strerror}", exc.errno) from exc
            self.syscalls += 1
            if not ready:
                return None
        self.drain()
        return self._rx.popleft() if self._rx else None

    def drain(self) -> int:
        """Read every frame waiting on the socket (up to BATCH_FRAMES) with one recvmmsg; how many."""
        return self._timed(self._drain)

    def _drain(self) -> int:
        for i in range(self._rx_used):  # recvmmsg wrote these: restore what it changed
            h = self._rx_hdrs[i].hdr
            h.controllen, h.flags = _CMSG_SPACE, 0
        n = self._libc.recvmmsg(self.fd, self._rx_hdrs, BATCH_FRAMES, MSG_DONTWAIT, None)
        self._rx_used = max(n, 0)
        self.syscalls += 1
        if n < 0:
            err = ctypes.get_errno()
            if err in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                return 0
            raise can.CanOperationError(f"Failed to receive: {errno.errorcode.get(err, err)}", err)
        now = None
        raw = self._rx_bufs.raw
        ctrl = self._rx_ctrl.raw
        for i in range(n):
            hdr = self._rx_hdrs[i]
            size = hdr.len
            frame = raw[i * CANFD_MTU : i * CANFD_MTU + size]
            stamp = None
            if hdr.hdr.controllen >= _CMSG.size:
                _len, level, kind, sec, nsec = _CMSG.unpack_from(ctrl, i * _CMSG_SPACE)
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    stamp = sec + nsec * 1e-9
            if stamp is None:
                now = time.time() if now is None else now
                stamp = now
            self._rx.append(self._message(frame, stamp, hdr.hdr.flags))
        self.frames_in += n
        return n

    def _message(self, frame: bytes, stamp: float, flags: int) -> can.Message:
        can_id, dlc, fd_flags, data = dissect_can_frame(frame)
        extended = bool(can_id & 0x80000000)
        return can.Message(
            timestamp=stamp,
            channel=self.channel,
            arbitration_id=can_id & (0x1FFFFFFF if extended else 0x7FF),
            is_extended_id=extended,
            is_remote_frame=bool(can_id & 0x40000000),
            is_error_frame=bool(can_id & 0x20000000),
            is_fd=len(frame) == CANFD_MTU,
            is_rx=not flags & socket.MSG_DONTROUTE,
            bitrate_switch=bool(fd_flags & 0x01),
            error_state_indicator=bool(fd_flags & 0x02),
            dlc=dlc,
            data=data,
        )

    # ---- send -------------------------------------------------------------------------------------
    def send(self, msgs: list[can.Message]) -> int:
        """Send ``msgs`` in order with as few sendmmsg calls as the transmit queue allows; how many went
        out (a full queue is waited on for up to SEND_RETRY_S, then the rest is not sent)."""
        return self._timed(self._send, msgs)

    def _send(self, msgs: list[can.Message]) -> int:
        frames = [build_can_frame(m) for m in msgs]
        if not frames:
            return 0
        buf = ctypes.create_string_buffer(b"".join(frames))
        iov = (_IoVec * len(frames))()
        hdrs = (_MMsgHdr * len(frames))()
        base, off = ctypes.addressof(buf), 0
        for i, f in enumerate(frames):
            iov[i].base, iov[i].len = base + off, len(f)
            hdrs[i].hdr.iov = ctypes.pointer(iov[i])
            hdrs[i].hdr.iovlen = 1
            off += len(f)
        sent, deadline = 0, None  # the retry deadline: read from the clock only once the queue is full
        while sent < len(frames):
            n = self._libc.sendmmsg(self.fd, ctypes.byref(hdrs[sent]), len(frames) - sent, 0)
            self.syscalls += 1
            if n > 0:
                sent += n
                continue
            err = ctypes.get_errno()
            if err not in (errno.ENOBUFS, errno.EAGAIN, errno.EINTR):
                break
            now = time.perf_counter()
            deadline = now + SEND_RETRY_S if deadline is None else deadline
            if now > deadline:
                break
            select.select([], [self.sock], [], SEND_RETRY_S)
            self.syscalls += 1
        self.frames_out += sent
        return sent


def batch_io_for(bus: can.BusABC) -> SocketcanBatch | None:
    """Batched I/O on ``bus`` if it is a python-can SocketCAN bus on Linux with sendmmsg/recvmmsg."""
    if build_can_frame is None or type(bus).__name__ != "SocketcanBus" or not hasattr(bus, "socket"):
        return None
    libc = _libc()
    return SocketcanBatch(bus, libc) if libc is not None else None
