"""The batched SocketCAN I/O's time accounting (hil_gateway.can.batch_io) without a CAN socket: a datagram
socket stands in (its drains find nothing), and a fake clock counts the reads."""

from __future__ import annotations

import socket
import time

import pytest

from hil_gateway.can.batch_io import IO_TIMING_EVERY, SocketcanBatch, _libc


class _SocketOnly:
    def __init__(self, sock: socket.socket) -> None:
        self.socket = sock
        self.channel = "stand-in"


def test_io_time_is_sampled_one_call_in_eight_and_scaled_to_every_call(monkeypatch) -> None:
    """Each clock read is a system call in User-Mode Linux: one drain or send in ``IO_TIMING_EVERY`` is
    timed (the first always) and io_s scales their mean up to every call."""
    libc = _libc()
    if libc is None:
        pytest.skip("no C library with recvmmsg")
    reads = []

    def clock() -> float:  # every read advances 1 ms: a timed call takes 1 ms
        reads.append(None)
        return 1e-3 * len(reads)

    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        batch = SocketcanBatch(_SocketOnly(a), libc)  # type: ignore[arg-type]
        monkeypatch.setattr(time, "perf_counter", clock)
        assert batch.drain() == 0 and len(reads) == 2 and batch.io_s == pytest.approx(1e-3)
        for _ in range(2 * IO_TIMING_EVERY - 1):
            assert batch.drain() == 0  # nothing waiting (a stand-in socket): recvmmsg says EAGAIN
        assert batch.syscalls == 2 * IO_TIMING_EVERY
        assert len(reads) == 4  # two of the sixteen calls timed
        assert batch.io_s == pytest.approx(2 * IO_TIMING_EVERY * 1e-3)  # 1 ms each, scaled to 16 calls
        assert batch.send([]) == 0  # sends count as calls too: the 17th call is timed
        assert len(reads) == 6 and batch.io_s == pytest.approx((2 * IO_TIMING_EVERY + 1) * 1e-3)
    finally:
        a.close()
        b.close()
