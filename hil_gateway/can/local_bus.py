"""An in-process CAN bus for the embedded demo and fault campaign: python-can's ``virtual`` bus without the
deep copy.

python-can's ``virtual`` interface hands every frame to each other bus on the channel as
``copy.deepcopy(msg)`` through a ``queue.Queue``: about 30 us a frame, 3 s of a 26 s Test 1 demo that moves
60+ frames a period. ``LocalBus`` gives each receiver a new ``can.Message`` with its own copy of the data
bytes (nothing mutable is shared, so a receiver may stamp ``channel`` or ``timestamp`` without the sender
or another receiver seeing it) through a ``collections.deque``; a blocking receive waits on a condition
that a sender only signals when someone is waiting.

Channels live in a ``LocalNetwork``: buses opened with the same network and channel name are one wire.
``open_bus`` (hil_gateway.can.buses) opens interface ``"local"`` on the process's default network, so two
configurations naming the same channel meet, as with ``virtual``. Same semantics as ``virtual`` otherwise:
a frame is stamped with the sending time, is not received by its sender (unless ``receive_own_messages``),
and frames are kept until read (nothing is dropped). Sending or receiving on a bus that is shut down (also a
receive waiting when it shuts down) raises ``can.CanOperationError``.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import can

LOCAL_INTERFACE = "local"


class LocalNetwork:
    """The channels of in-process buses: channel name -> the buses open on it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._channels: dict[str, list[LocalBus]] = {}

    def attach(self, bus: LocalBus) -> None:
        with self._lock:
            peers = list(self._channels.get(bus.channel_name, ()))
            self._channels[bus.channel_name] = [*peers, bus]

    def detach(self, bus: LocalBus) -> None:
        with self._lock:
            peers = [b for b in self._channels.get(bus.channel_name, ()) if b is not bus]
            if peers:
                self._channels[bus.channel_name] = peers
            else:
                self._channels.pop(bus.channel_name, None)

    def peers(self, channel: str) -> list[LocalBus]:
        """The buses on ``channel`` (a snapshot: attach/detach replace the list, never change it)."""
        return self._channels.get(channel, [])


DEFAULT_NETWORK = LocalNetwork()
"""The network ``open_bus`` uses for interface ``"local"`` (one per process, like python-can's virtual
channels)."""


class LocalBus(can.BusABC):
    """One node on an in-process channel (see the module docstring).

    Args:
        channel: the channel name; buses with the same name on the same network are one wire.
        network: the ``LocalNetwork`` (default: the process's).
        receive_own_messages: also receive the frames this bus sends.
    """

    def __init__(
        self,
        channel: Any = "local",
        network: LocalNetwork | None = None,
        receive_own_messages: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel_name = str(channel)
        self.channel_info = f"in-process channel {self.channel_name!r}"
        self._network = network if network is not None else DEFAULT_NETWORK
        self._own = receive_own_messages
        self._rx: deque[can.Message] = deque()
        self._cond = threading.Condition(threading.Lock())
        self._waiting = False
        self._open = True
        self._network.attach(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Hand ``msg`` to every other bus on the channel (stamped now); CanOperationError once shut down."""
        del timeout
        if not self._open:
            raise can.CanOperationError("local bus is shut down")
        stamp = time.time()
        data = bytes(msg.data) if msg.data is not None else b""
        for bus in self._network.peers(self.channel_name):
            if bus is self and not self._own:
                continue
            bus._deliver(
                can.Message(
                    timestamp=stamp,
                    arbitration_id=msg.arbitration_id,
                    is_extended_id=msg.is_extended_id,
                    is_remote_frame=msg.is_remote_frame,
                    is_error_frame=msg.is_error_frame,
                    channel=self.channel_name,
                    dlc=msg.dlc,
                    data=data,
                    is_fd=msg.is_fd,
                    bitrate_switch=msg.bitrate_switch,
                    error_state_indicator=msg.error_state_indicator,
                )
            )

    def _deliver(self, msg: can.Message) -> None:
        self._rx.append(msg)
        if self._waiting:
            with self._cond:
                self._cond.notify()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            return self._rx.popleft(), False
        except IndexError:
            pass
        if not self._open:
            raise can.CanOperationError("local bus is shut down")
        if timeout is not None and timeout <= 0.0:
            return None, False
        with self._cond:
            self._waiting = True
            try:
                self._cond.wait_for(lambda: bool(self._rx) or not self._open, timeout)
            finally:
                self._waiting = False
        try:
            return self._rx.popleft(), False
        except IndexError:
            if not self._open:  # shut down while waiting
                raise can.CanOperationError("local bus is shut down") from None
            return None, False

    def shutdown(self) -> None:
        """Leave the channel (frames still queued here are discarded)."""
        if self._open:
            self._open = False
            self._network.detach(self)
            with self._cond:
                self._cond.notify_all()
        super().shutdown()
