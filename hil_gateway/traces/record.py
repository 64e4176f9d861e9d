"""Record CAN frames into a trace file in any format python-can writes, with size-based rotation.

The format follows the file name's extension (python-can's ``can.Logger`` rules): ``.blf`` (Vector
binary), ``.asc`` (Vector ASCII), ``.log`` (candump ``-l`` / ``-L`` text), ``.trc`` (PEAK), ``.csv``,
``.txt`` (human readable), ``.mf4`` and ``.db`` (no rotation), optionally followed by ``.gz``.

Timestamps are whatever the bus puts into ``can.Message.timestamp``: on ``socketcan`` that is the
kernel's receive timestamp (python-can enables ``SO_TIMESTAMPNS``), on ``pcan``/``vector``/``kvaser``
the interface's hardware timestamp, on ``virtual`` the sender's ``time.time()``.
"""

from __future__ import annotations

import copy
import dataclasses
import pathlib
import threading
import time
from collections.abc import Iterator, Sequence
from typing import ClassVar

import can

from hil_gateway.can.buses import IN_PROCESS_INTERFACES
from hil_gateway.can.config import CanConfig
from hil_gateway.traces.busmap import (
    FORMAT_CHANNELS,
    RELATIVE_TIME_FORMATS,
    BusMap,
    Wire,
    embed_line,
    gateway_sent_ids,
    sidecar_path,
    trace_suffix,
    wires_of_config,
    write_db_table,
)

__all__ = ["ROTATING_FORMATS", "TraceRecorder", "gateway_trace_recorder", "record", "trace_suffix"]

# Formats whose python-can writer reports its size, so they can rotate (SizedRotatingLogger + .trc).
ROTATING_FORMATS: frozenset[str] = frozenset({".asc", ".blf", ".csv", ".log", ".txt", ".trc"})


class _SizedRotatingTraceLogger(can.SizedRotatingLogger):
    """python-can's SizedRotatingLogger, also accepting ``.trc`` (TRCWriter knows its file size)."""

    _supported_formats: ClassVar[set[str]] = set(ROTATING_FORMATS)


def _mf4_available() -> bool:
    try:
        import asammdf  # noqa: F401
    except ImportError:
        return False
    return True


class TraceRecorder(can.Listener):
    """A python-can Listener that writes every frame it receives into a trace file.

    Args:
        path: output file; the extension picks the format (see module docstring).
        max_bytes: rotate when the current file reaches this size, bytes (None or 0: never). A rotated
            file is renamed ``<stem>_<date>T<time>_#NNN<suffix>`` and a new ``path`` is started.
        bus_map: what the channels are (wires with their bus names and DBC files, e.g. from
            :func:`hil_gateway.traces.busmap.wires_of_config`). Given, the recorder writes each frame with
            its wire's channel as the format keeps it (a name, or the wire's number 0, 1, ... for
            BLF/ASC/TRC/MF4) and writes the map next to every file it wrote (``TRACE.buses.json``) and
            inside ``.asc``/``.trc``/``.db`` files. Frames arrive with a bus name or a device channel.
        sent_ids: standard CAN ids of the frames "we" send (the gateway's); given, each frame's direction
            flag is set from it (T for those ids, R for the rest) instead of what the interface said.
        name_by: in formats that keep channel names (``.log``): ``"device"`` writes the wire's device
            channel (``vcan0``), ``"bus"`` its first bus name (``drive``).

    Use it with ``can.Notifier(bus_or_buses, [recorder])`` or call :meth:`on_message_received` yourself.
    It is thread-safe (a Notifier on two buses calls it from two threads). ``stop()`` flushes and
    closes; frames arriving after ``stop()`` are counted in ``dropped_after_stop`` and ignored.

    Raises:
        ValueError: unknown extension, rotation asked for a format that cannot rotate, a bus map with
            several wires for a format that keeps no channel (.csv, .db), or .mf4 without asammdf.
    """

    def __init__(
        self,
        path: str | pathlib.Path,
        max_bytes: int | None = None,
        bus_map: BusMap | None = None,
        sent_ids: frozenset[int] | None = None,
        name_by: str = "device",
    ) -> None:
        self.path = pathlib.Path(path)
        if name_by not in ("device", "bus"):
            raise ValueError(f"name_by must be 'device' or 'bus', got {name_by!r}")
        self.name_by = name_by
        self.max_bytes = int(max_bytes or 0)
        if self.max_bytes < 0:
            raise ValueError(f"max_bytes must be >= 0, got {max_bytes}")
        suffix = self.suffix = trace_suffix(self.path)
        if suffix not in can.io.logger.MESSAGE_WRITERS:
            known = ", ".join(sorted(can.io.logger.MESSAGE_WRITERS))
            raise ValueError(f"cannot record into {self.path.name!r}: unknown trace format (known: {known})")
        if self.max_bytes and (suffix not in ROTATING_FORMATS or self.path.suffix.lower() == ".gz"):
            raise ValueError(
                f"size-based rotation is not available for {suffix!r} files "
                f"(rotating formats: {', '.join(sorted(ROTATING_FORMATS))}, uncompressed)"
            )
        if suffix == ".mf4" and not _mf4_available():
            raise ValueError(
                f"cannot record into {self.path.name!r}: .mf4 needs the asammdf package "
                "(pip install 'hil-gateway[mf4]')"
            )
        self._channel_kind = FORMAT_CHANNELS.get(suffix, "name")
        self._wires: list[Wire] = []
        self._wire_of: dict[str, int] = {}
        self.bus_map = bus_map
        if bus_map is not None:
            if self._channel_kind is None and len(bus_map.wires) > 1:
                raise ValueError(
                    f"cannot record {len(bus_map.wires)} buses into {self.path.name!r}: {suffix} files keep "
                    "no channel, so the buses could not be told apart; use .log, .blf, .asc, .trc or .mf4, "
                    "or record one bus per file"
                )
            for w in bus_map.wires:
                self._add_wire(w)
        self.sent_ids = sent_ids
        self.unmapped: dict[str, int] = {}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._writer: can.io.generic.MessageWriter | can.BaseRotatingLogger
        if self.max_bytes:
            self._writer = _SizedRotatingTraceLogger(base_filename=self.path, max_bytes=self.max_bytes)
        else:
            self._writer = can.Logger(self.path)
        self.frames_written = 0
        self.dropped_after_stop = 0
        self.kernel_dropped: int | None = None  # set by the caller when it knows (SO_RXQ_OVFL)
        self._first_ts: list[float] = []  # first frame time of each file (rotation: one per piece)
        self._stopped = False
        if bus_map is not None:
            self._write_sidecars([self.path])  # at once, so a crashed recording still carries its meaning

    # ------------------------------------------------------------------ channels
    def _written_channel(self, k: int, wire: Wire, incoming: str | None) -> str | int | None:
        if self._channel_kind is None:
            return None
        if self._channel_kind == "number":
            return k
        if self.name_by == "bus" and wire.buses:
            return wire.buses[0]
        return wire.device_channel or (wire.buses[0] if wire.buses else incoming)

    def _add_wire(self, wire: Wire, incoming: str | None = None) -> int:
        k = len(self._wires)
        wire = dataclasses.replace(wire, channel=self._written_channel(k, wire, incoming))
        self._wires.append(wire)
        for key in (*wire.buses, wire.device_channel, incoming):
            if key is not None:
                self._wire_of.setdefault(str(key), k)
        return k

    def _prepare(self, msg: can.Message) -> can.Message:
        """The frame as written: its wire's channel and (with ``sent_ids``) our direction flag."""
        out = msg
        if self.bus_map is not None:
            key = str(msg.channel)
            k = self._wire_of.get(key)
            if k is None:  # a channel the map does not name: counted; its own wire where the format can
                self.unmapped[key] = 0
                if self._channel_kind is None:
                    k = 0
                    self._wire_of[key] = 0
                else:
                    k = self._add_wire(Wire(None, (), (), None, key), incoming=key)
            if key in self.unmapped:
                self.unmapped[key] += 1
            channel = self._wires[k].channel
            if channel != msg.channel:
                out = copy.copy(msg)
                out.channel = channel
        if self.sent_ids is not None:
            tx = not msg.is_extended_id and msg.arbitration_id in self.sent_ids
            if out.is_rx == tx:
                out = copy.copy(out) if out is msg else out
                out.is_rx = not tx
        return out

    def current_map(self) -> BusMap | None:
        """The bus map as written so far (None when the recorder was given none)."""
        if self.bus_map is None:
            return None
        notes = list(self.bus_map.notes)
        for key, n in self.unmapped.items():
            notes.append(
                f"{n} frames arrived on channel {key!r}, which the recording's bus map does not name"
            )
        return dataclasses.replace(
            self.bus_map,
            wires=tuple(self._wires),
            trace_format=self.suffix,
            frames=self.frames_written,
            dropped=self.kernel_dropped,
            notes=tuple(notes),
        )

    # ------------------------------------------------------------------ files
    @property
    def rollover_count(self) -> int:
        """How many times the file was rotated."""
        return int(getattr(self._writer, "rollover_count", 0))

    def files(self) -> list[pathlib.Path]:
        """Every file this recorder wrote: rotated pieces (oldest first) then the current one."""
        stem = self.path.name[: -len("".join(self.path.suffixes))] if self.path.suffixes else self.path.name
        pieces = sorted(p for p in self.path.parent.glob(f"{stem}_*_#*{''.join(self.path.suffixes[-2:])}"))
        pieces.sort(key=lambda p: p.name.rsplit("#", 1)[-1])
        return [*pieces, self.path] if self.path.exists() else pieces

    def _write_sidecars(self, files: list[pathlib.Path]) -> None:
        bus_map = self.current_map()
        if bus_map is None:
            return
        for i, f in enumerate(files):
            origin = None
            if self.suffix in RELATIVE_TIME_FORMATS and i < len(self._first_ts):
                origin = self._first_ts[i]
            sidecar_path(f).write_text(dataclasses.replace(bus_map, time_origin_s=origin).dumps() + "\n")

    def on_message_received(self, msg: can.Message) -> None:
        """Write one frame (called by a can.Notifier)."""
        with self._lock:
            if self._stopped:
                self.dropped_after_stop += 1
                return
            out = self._prepare(msg)
            before = self.rollover_count
            self._writer.on_message_received(out)
            if self.frames_written == 0 or self.rollover_count != before:
                self._first_ts.append(float(out.timestamp))
            self.frames_written += 1

    def on_error(self, exc: Exception) -> None:
        """A Notifier reports a bus error here; the recorder keeps its file and goes on."""

    def stop(self) -> None:
        """Flush and close the file(s), then write the bus map next to (and, where it fits, into) each.
        Safe to call twice."""
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
            bus_map = self.current_map()
            if bus_map is not None and not self.path.name.lower().endswith(".gz"):
                origin = (
                    self._first_ts[-1] if self._first_ts and self.suffix in RELATIVE_TIME_FORMATS else None
                )
                line = embed_line(self.suffix, dataclasses.replace(bus_map, time_origin_s=origin))
                writer = getattr(self._writer, "writer", self._writer)  # the rotating logger's current file
                file = getattr(writer, "file", None)
                if line is not None and file is not None:
                    file.write(line)
            self._writer.stop()
            if bus_map is not None:
                if self.suffix == ".db" and self.path.exists():
                    write_db_table(self.path, bus_map)
                self._write_sidecars(self.files())

    def __enter__(self) -> TraceRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def gateway_trace_recorder(path: str | pathlib.Path, can_cfg: CanConfig, max_bytes: int | None = None):
    """A :class:`TraceRecorder` for a gateway run on ``can_cfg``: the bus map of its wires (bus names, DBC
    files) kept with the trace, and the direction flag from the gateway's point of view (T: its frames).
    Channel names in ``.log``: the device channel (``vcan0``); on in-process (``virtual``, ``local``) buses
    the bus name (``drive``)."""
    wires = wires_of_config(can_cfg)
    return TraceRecorder(
        path,
        max_bytes=max_bytes,
        bus_map=BusMap(wires=tuple(wires)),
        sent_ids=gateway_sent_ids(can_cfg),
        name_by="bus" if all(w.interface in IN_PROCESS_INTERFACES for w in wires) else "device",
    )


@dataclasses.dataclass(frozen=True)
class RecordLimits:
    """When a recording loop ends (besides its ``stop`` event).

    Attributes:
        duration_s: wall-clock time to record, s (None: until stopped).
        max_frames: frames to write (None: no limit).
        poll_s: how often the loop looks at the limits and the stop event, s.
    """

    duration_s: float | None = None
    max_frames: int | None = None
    poll_s: float = 0.05

    def waits(self, stop: threading.Event, recorder: TraceRecorder) -> Iterator[float]:
        """A recording loop's waits, s (``poll_s``, shortened to the end of ``duration_s``), until ``stop``
        is set, ``duration_s`` has passed or ``max_frames`` frames were written."""
        t_end = None if self.duration_s is None else time.monotonic() + self.duration_s
        while not stop.is_set():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                return
            if self.max_frames is not None and recorder.frames_written >= self.max_frames:
                return
            yield self.poll_s if t_end is None else max(0.0, min(self.poll_s, t_end - now))


def record(
    buses: Sequence[can.BusABC],
    recorder: TraceRecorder,
    stop: threading.Event,
    limits: RecordLimits = RecordLimits(),
) -> int:
    """Record every frame of ``buses`` into ``recorder`` until ``stop`` is set or ``limits`` end it.
    Returns the number of frames written.

    Frames from all buses go into one file; each keeps its ``channel`` (e.g. ``can0``/``can1``).
    """
    notifier = can.Notifier(list(buses), [recorder], timeout=limits.poll_s)
    try:
        for wait_s in limits.waits(stop, recorder):
            stop.wait(wait_s)
    finally:
        notifier.stop()
        recorder.stop()
    return recorder.frames_written


def record_socketcan(
    reader, recorder: TraceRecorder, stop: threading.Event, limits: RecordLimits = RecordLimits()
) -> int:
    """As :func:`record`, from a :class:`hil_gateway.traces.socketcan_rx.SocketcanReader` in this thread
    (no Notifier threads); the kernel's drop count goes into ``recorder.kernel_dropped`` (and so into the
    trace's bus map). Frames read together from two interfaces are written in time stamp order."""
    try:
        for wait_s in limits.waits(stop, recorder):
            msgs = reader.read(wait_s)
            if len(reader.channels) > 1:
                msgs.sort(key=lambda m: m.timestamp)
            for m in msgs:
                recorder.on_message_received(m)
            if not msgs:
                reader.poll_drops()
            recorder.kernel_dropped = reader.total_dropped
        for m in reader.read(0.0):  # what is already queued when asked to stop
            recorder.on_message_received(m)
        recorder.kernel_dropped = reader.poll_drops()
    finally:
        recorder.stop()
    return recorder.frames_written
