"""The in-process ``local`` bus: python-can virtual's semantics without its deep copy per frame."""

from __future__ import annotations

import threading
import time

import can
import pytest

from hil_gateway.can.buses import CanBuses, open_bus, with_interface
from hil_gateway.can.config import BusConfig, load_can_config
from hil_gateway.can.local_bus import LOCAL_INTERFACE, LocalBus, LocalNetwork


def test_frames_reach_the_others_on_the_channel_as_copies():
    net = LocalNetwork()
    a, b, c = (LocalBus("w", network=net) for _ in range(3))
    other = LocalBus("elsewhere", network=net)
    try:
        msg = can.Message(arbitration_id=0x181, data=bytearray(b"\x01\x02"), is_extended_id=False)
        a.send(msg)
        got_b, got_c = b.recv(0.0), c.recv(0.0)
        assert a.recv(0.0) is None and other.recv(0.0) is None  # not the sender, not another channel
        assert got_b is not msg and got_c is not msg and got_b is not got_c
        assert bytes(got_b.data) == b"\x01\x02" and got_b.channel == "w" and got_b.timestamp > 0
        msg.data[0] = 0xFF  # the sender reuses its buffer: what was delivered does not change
        got_b.channel = "drive"  # a receiver stamps its copy: the other receiver does not see it
        assert bytes(got_c.data) == b"\x01\x02" and got_c.channel == "w"
    finally:
        for bus in (a, b, c, other):
            bus.shutdown()


def test_a_blocking_receive_wakes_on_a_send_and_on_shutdown():
    net = LocalNetwork()
    a, b = LocalBus("w", network=net), LocalBus("w", network=net)
    got: list = []
    t = threading.Thread(target=lambda: got.append(b.recv(5.0)))
    t.start()
    time.sleep(0.05)
    a.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
    t.join(2.0)
    assert not t.is_alive() and got and got[0].arbitration_id == 0x80
    t0 = time.monotonic()
    assert b.recv(0.05) is None and time.monotonic() - t0 >= 0.04  # times out when nothing comes
    errors: list = []

    def wait() -> None:
        try:
            b.recv(5.0)
        except can.CanOperationError as exc:
            errors.append(exc)

    waiter = threading.Thread(target=wait)
    waiter.start()
    time.sleep(0.05)
    b.shutdown()
    waiter.join(2.0)
    assert not waiter.is_alive() and errors  # the waiter is told at once, it does not sit out its 5 s
    with pytest.raises(can.CanOperationError):
        b.send(can.Message(arbitration_id=0x80))
    a.shutdown()


def test_open_bus_and_can_buses_use_it_by_configuration():
    bus = open_bus(BusConfig(interface=LOCAL_INTERFACE, channel="cfg-test"))
    assert isinstance(bus, LocalBus)
    bus.shutdown()
    cfg = with_interface(load_can_config(), LOCAL_INTERFACE, prefix="local-test")
    assert {b.channel for b in cfg.buses.values()} == {f"local-test-{n}" for n in cfg.buses}
    name = cfg.drives.bus
    with CanBuses(cfg, threads=False) as gw, CanBuses(cfg, threads=False) as plant:
        assert (
            gw.send(name, [can.Message(arbitration_id=0x200 + i, is_extended_id=False) for i in range(5)])
            == 5
        )
        ids = []
        while (item := plant.recv(0.0)) is not None:
            ids.append(item[1].arbitration_id)
        assert ids == [0x200 + i for i in range(5)]
