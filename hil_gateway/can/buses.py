"""The buses by name: the one bus protocol (``BusSet``), python-can buses (``CanBuses``), retargeting.

Bus names that share interface + channel are one wire: it is opened once and frames received on it are
reported under the first of those names (the codec decodes frames of every alias on it).
"""

from __future__ import annotations

import dataclasses
import math
import queue
import select
import time
from collections import Counter
from collections.abc import Iterable
from typing import Any, Protocol

import can

from hil_gateway.can.batch_io import SocketcanBatch, batch_io_for
from hil_gateway.can.config import BusConfig, CanConfig
from hil_gateway.can.local_bus import LOCAL_INTERFACE, LocalBus

RECV_ERROR_PAUSE_S = 0.01  # after a failed receive, wait this long before the next try, s
RX_QUEUE_MAX = 20_000  # frames waiting between the receive threads and the caller; more are dropped, counted
POLL_PAUSE_S = 0.0002  # several wires read in the caller's thread: pause between rounds of polls, s
IN_PROCESS_INTERFACES = ("virtual", LOCAL_INTERFACE)  # wires that exist only inside this process


class BusSet(Protocol):
    """Send and receive CAN frames by bus name: what the gateway, the plant emulator, the bench client
    and replay-check need from the buses.

    Implemented by ``CanBuses`` (python-can, any interface), ``hil_gateway.hil.plant_side.DirectBuses``
    (the demo's plant side: recorded, with scripted drops) and ``hil_gateway.traces.replay_check
    .ReplayBuses`` (a recorded cycle's feedback).
    """

    def send(self, bus_name: str, msgs: can.Message | Iterable[can.Message]) -> int:
        """Send one frame or several in order on bus ``bus_name``; returns how many went out."""
        ...

    def recv(self, timeout_s: float | None = 0.0) -> tuple[str, can.Message] | None:
        """The next received frame as (bus name, frame), or None after ``timeout_s`` (None: wait)."""
        ...


def with_interface(
    cfg: CanConfig,
    interface: str | None = None,
    channel: str | None = None,
    *,
    leg_channel: str | None = None,
    prefix: str | None = "hil",
) -> CanConfig:
    """A copy of ``cfg`` with its buses moved (the ``--bus`` / ``--channel`` options of the commands).

    Args:
        interface: every bus on this python-can interface (None: each keeps its own).
        channel: every bus on this channel: both device groups on one wire (their COB-IDs are distinct by
            the config's own check). None: each bus keeps its channel, except in-process (``virtual``,
            ``local``) with a
            ``prefix``: one in-process channel per configured bus, ``<prefix>-<bus name>``, so parallel
            runs with different prefixes never see each other.
        leg_channel: the cylinder (leg) bus on this channel instead, when it is a bus of its own.
        prefix: see ``channel`` (None: virtual buses keep their channels too).

    A bus moved to another interface loses its extra ``can.Bus`` arguments (``kwargs``, the old
    interface's options); one that stays on its interface keeps them.
    """
    buses: dict[str, BusConfig] = {}
    leg, drive = cfg.cylinders.bus, cfg.drives.bus
    for name, bus in cfg.buses.items():
        new_interface = interface or bus.interface
        if name == leg and leg != drive and leg_channel is not None:
            ch = leg_channel
        elif channel is not None:
            ch = channel
        elif new_interface in IN_PROCESS_INTERFACES and prefix is not None:
            ch = f"{prefix}-{name}"
        else:
            ch = bus.channel
        kwargs = bus.kwargs if new_interface == bus.interface else {}
        buses[name] = dataclasses.replace(bus, interface=new_interface, channel=ch, kwargs=kwargs)
    return dataclasses.replace(cfg, buses=buses)


def open_bus(bus_cfg: BusConfig, **overrides: Any) -> can.BusABC:
    """``can.Bus`` for one bus configuration (bitrate only where the interface takes one); interface
    ``"local"`` is ``hil_gateway.can.local_bus.LocalBus`` (in-process, no deep copy per frame)."""
    if bus_cfg.interface == LOCAL_INTERFACE:
        return LocalBus(channel=bus_cfg.channel, **{**bus_cfg.kwargs, **overrides})
    kwargs: dict[str, Any] = {"interface": bus_cfg.interface, "channel": bus_cfg.channel}
    if bus_cfg.interface not in ("virtual", "socketcan", "udp_multicast"):
        kwargs["bitrate"] = bus_cfg.bitrate  # socketcan: bitrate is set with `ip link`; virtual: ignored
    if bus_cfg.fd:
        kwargs["fd"] = True
    kwargs.update(bus_cfg.kwargs)
    kwargs.update(overrides)
    return can.Bus(**kwargs)


class CanBuses:
    """The configured buses (a ``BusSet``), opened at construction; use as a context manager (``shutdown``
    closes).

    Args:
        cfg: the ``[can]`` configuration.
        names: the bus names to open (default: the buses the configuration uses).
        threads: with several wires, receive on one python-can Notifier thread per wire (default);
            False: ``recv`` polls every wire in the caller's thread (deterministic, for an in-process
            plant pumped by the gateway). One wire is always read in the caller's thread.
        overrides: extra ``can.Bus`` arguments for every bus.
    """

    def __init__(
        self, cfg: CanConfig, names: Iterable[str] | None = None, *, threads: bool = True, **overrides: Any
    ) -> None:
        self.cfg = cfg
        self.errors: Counter = Counter()
        wanted = list(names) if names is not None else cfg.used_buses()
        for n in wanted:
            if n not in cfg.buses:
                raise ValueError(f"unknown bus {n!r} (configured: {', '.join(cfg.buses)})")
        self._by_key: dict[tuple[str, str], can.BusABC] = {}
        self._name_of_key: dict[tuple[str, str], str] = {}
        self._queue: queue.Queue[tuple[str, can.Message]] = queue.Queue(maxsize=RX_QUEUE_MAX)
        self._notifiers: list[can.Notifier] = []
        self._direct: tuple[str, can.BusABC] | None = None
        self._polled: list[tuple[str, can.BusABC, SocketcanBatch | None]] = []
        self._poll_sockets: list[Any] = []  # the polled wires' sockets when every one is batched (select)
        # SocketCAN wires read in the caller's thread and every send: many frames per system call
        self._batch: dict[tuple[str, str], SocketcanBatch] = {}
        try:
            for n in wanted:
                key = cfg.buses[n].physical_key
                if key in self._by_key:
                    continue
                self._by_key[key] = open_bus(cfg.buses[n], **overrides)
                self._name_of_key[key] = n
            # one wire: ``recv`` reads the bus in the caller's thread (no receive thread handing every frame
            # over through a queue: a thread wake-up and a GIL hand-over per frame, about 3.5 ms of a
            # realtime cycle over vcan in UML, docs/service.md); several wires: one thread per wire
            for key, bus in self._by_key.items():
                batch = batch_io_for(bus)
                if batch is not None:
                    self._batch[key] = batch
            if len(self._by_key) == 1:
                ((key, bus),) = self._by_key.items()
                self._direct = (self._name_of_key[key], bus)
            elif not threads:
                self._polled = [
                    (self._name_of_key[key], bus, self._batch.get(key)) for key, bus in self._by_key.items()
                ]
                self._poll_sockets = [b.sock for _n, _bus, b in self._polled if b is not None]
            else:
                for key, bus in self._by_key.items():
                    name = self._name_of_key[key]
                    self._notifiers.append(can.Notifier(bus, [self._listener(name)], timeout=0.05))
        except Exception:
            self.shutdown()
            raise

    def _listener(self, name: str) -> can.Listener:
        q = self._queue
        errors = self.errors

        class _ToQueue(can.Listener):
            def on_message_received(self, msg: can.Message) -> None:
                try:  # bounded: a flood the caller cannot keep up with is dropped and counted
                    q.put_nowait((name, msg))
                except queue.Full:
                    errors[f"rx_overflow:{name}"] += 1

            def on_error(self, exc: Exception) -> None:
                # called in the receive thread when bus.recv raised (e.g. the interface went down): count
                # it and keep receiving (python-can would otherwise end the thread silently); the pause
                # keeps a persistent error from spinning the CPU
                errors[f"recv_failed:{name}"] += 1
                time.sleep(RECV_ERROR_PAUSE_S)

        return _ToQueue()

    def bus(self, name: str) -> can.BusABC:
        """The python-can bus object carrying bus ``name``."""
        return self._by_key[self.cfg.buses[name].physical_key]

    @property
    def names(self) -> list[str]:
        """One name per opened wire."""
        return list(self._name_of_key.values())

    def wire_name(self, name: str) -> str:
        """The name frames received on bus ``name``'s wire are reported under."""
        return self._name_of_key[self.cfg.buses[name].physical_key]

    def send(self, bus_name: str, msgs: can.Message | Iterable[can.Message]) -> int:
        """Send one frame or a list in order; returns how many went out. Bus errors are counted
        (``errors["send_failed:<name>"]``; receive errors: ``errors["recv_failed:<name>"]``)."""
        key = self.cfg.buses[bus_name].physical_key
        bus = self._by_key[key]
        items = [msgs] if isinstance(msgs, can.Message) else list(msgs)
        batch = self._batch.get(key)
        if batch is not None:
            sent = batch.send(items)
            if sent < len(items):
                self.errors[f"send_failed:{bus_name}"] += len(items) - sent
            return sent
        sent = 0
        for m in items:
            try:
                bus.send(m)
                sent += 1
            except can.CanError:
                self.errors[f"send_failed:{bus_name}"] += 1
        return sent

    def recv(self, timeout_s: float | None = 0.0) -> tuple[str, can.Message] | None:
        """Next received frame from any bus as (bus name, message), or None after ``timeout_s``."""
        if self._direct is not None:
            name, bus = self._direct
            timeout = timeout_s if timeout_s is None else max(0.0, timeout_s)
            batch = self._batch.get(self.cfg.buses[name].physical_key)
            try:
                msg = batch.recv(timeout) if batch is not None else bus.recv(timeout=timeout)
            except can.CanError:  # e.g. the interface went down: count it, the caller retries
                self.errors[f"recv_failed:{name}"] += 1
                time.sleep(RECV_ERROR_PAUSE_S)
                return None
            return None if msg is None else (name, msg)
        if self._polled:
            return self._poll(timeout_s)
        try:
            if timeout_s is None:
                return self._queue.get()
            if timeout_s <= 0:
                return self._queue.get_nowait()
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def _poll(self, timeout_s: float | None) -> tuple[str, can.Message] | None:
        """Several wires without threads: poll each in turn until a frame arrives or ``timeout_s``."""
        end = math.inf if timeout_s is None else time.perf_counter() + timeout_s
        sockets = self._poll_sockets
        while True:
            for name, bus, batch in self._polled:
                try:
                    msg = batch.recv(0.0) if batch is not None else bus.recv(timeout=0.0)
                except can.CanError:
                    self.errors[f"recv_failed:{name}"] += 1
                    continue
                if msg is not None:
                    return name, msg
            left = end - time.perf_counter()
            if left <= 0:
                return None
            if len(sockets) == len(self._polled):  # every wire batched: sleep until one has a frame
                try:
                    select.select(sockets, [], [], min(left, 1.0))
                except OSError:
                    time.sleep(POLL_PAUSE_S)
            else:
                time.sleep(POLL_PAUSE_S)

    def io_stats(self) -> dict[str, float]:
        """System calls, frames and I/O wall time (``io_s``, s) of the batched SocketCAN wires
        (hil_gateway.can.batch_io); zeros when no wire is batched (other interfaces: python-can's own
        calls, not counted)."""
        b = list(self._batch.values())
        return {
            "batched_wires": len(b),
            "syscalls": sum(x.syscalls for x in b),
            "frames_in": sum(x.frames_in for x in b),
            "frames_out": sum(x.frames_out for x in b),
            "io_s": sum(x.io_s for x in b),
        }

    def shutdown(self) -> None:
        """Stop the receive threads and close every bus."""
        for n in self._notifiers:
            n.stop()
        self._notifiers.clear()
        self._direct = None
        self._polled = []
        for bus in self._by_key.values():
            bus.shutdown()
        self._by_key.clear()

    def __enter__(self) -> CanBuses:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()
