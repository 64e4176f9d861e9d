"""Batched SocketCAN I/O (hil_gateway.can.batch_io) on real SocketCAN: many frames per system call, in
order, with kernel timestamps, the same frames python-can sends and receives one by one."""

from __future__ import annotations

import time

import can
import pytest

from hil_gateway.can.batch_io import batch_io_for
from hil_gateway.can.buses import CanBuses, with_interface
from hil_gateway.can.config import load_can_config

pytestmark = pytest.mark.vcan


def _frames(n: int) -> list[can.Message]:
    out = []
    for i in range(n):
        if i % 3 == 2:
            out.append(can.Message(arbitration_id=0x18FF0000 + i, is_extended_id=True, data=bytes([i] * 8)))
        else:
            out.append(can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=bytes(range(i % 9))))
    return out


def _same(a: can.Message, b: can.Message) -> bool:
    return (a.arbitration_id, a.is_extended_id, bytes(a.data), a.dlc) == (
        b.arbitration_id,
        b.is_extended_id,
        bytes(b.data),
        b.dlc,
    )


def test_a_batch_goes_out_and_comes_in_with_few_system_calls(vcan0: str) -> None:
    tx_bus = can.Bus(interface="socketcan", channel=vcan0)
    rx_bus = can.Bus(interface="socketcan", channel=vcan0)
    plain = can.Bus(interface="socketcan", channel=vcan0)  # python-can's own receive, for comparison
    try:
        tx, rx = batch_io_for(tx_bus), batch_io_for(rx_bus)
        assert tx is not None and rx is not None
        sent = _frames(60)
        t0 = time.time()
        assert tx.send(sent) == 60
        assert tx.syscalls <= 2  # one sendmmsg (a retry at most if the queue was full)
        got = []
        while len(got) < 60:
            msg = rx.recv(2.0)
            assert msg is not None, f"only {len(got)} of 60 frames arrived"
            got.append(msg)
        assert rx.syscalls <= 8  # select + recvmmsg per burst, not two per frame
        assert all(_same(a, b) for a, b in zip(sent, got, strict=True))
        assert all(t0 - 1.0 <= m.timestamp <= time.time() + 1.0 for m in got)  # kernel receive stamps
        assert all(got[i].timestamp <= got[i + 1].timestamp for i in range(59))
        ref = [plain.recv(2.0) for _ in range(60)]
        assert all(m is not None and _same(a, m) for a, m in zip(sent, ref, strict=True))
        # the attributes python-can reads from the same kernel frames
        assert [(m.channel, m.is_rx, m.is_fd) for m in got] == [(m.channel, m.is_rx, m.is_fd) for m in ref]
        assert all(abs(a.timestamp - b.timestamp) < 0.05 for a, b in zip(got, ref, strict=True))
        assert rx.recv(0.0) is None  # nothing left, no wait
    finally:
        for b in (tx_bus, rx_bus, plain):
            b.shutdown()


def test_can_buses_use_batches_on_socketcan(vcan0: str) -> None:
    cfg = with_interface(load_can_config(), "socketcan", vcan0)  # every bus on the one wire
    name = next(iter(cfg.buses))
    with CanBuses(cfg, threads=False) as a, CanBuses(cfg, threads=False) as b:
        assert a.io_stats()["batched_wires"] == 1
        assert a.send(name, _frames(30)) == 30
        got = [b.recv(timeout_s=2.0) for _ in range(30)]
        assert all(item is not None for item in got)
        assert [m.arbitration_id for _n, m in got] == [m.arbitration_id for m in _frames(30)]
        stats_a, stats_b = a.io_stats(), b.io_stats()
        assert stats_a["frames_out"] == 30 and stats_a["syscalls"] <= 2
        assert stats_b["frames_in"] == 30 and stats_b["syscalls"] < 30
