"""Decode a CAN trace through our DBC files and codec into physical (SI) signals.

Every frame goes through :class:`hil_gateway.can.codec.Codec` (NMEA 2000 fast packets reassembled there).
A frame the codec drops is a *bad frame*: it is listed with the reason the codec counted for it
(``unknown_id``, ``bad_length``, ``bad_crc``, ``counter_skip``, ``out_of_range``, ``fast_packet_incomplete``,
...; see docs/can-interface.md). Frames that are fine but not for us (``codec.ignored``, e.g. an INS PGN from
another source address) are counted, not listed as bad.

Which configured bus a trace channel belongs to: an explicit ``channel_map`` first (the trace's own bus
map, docs/traces.md, gives it), then a bus name (``drive``, ``leg``), then the configured channel names
(``can0`` matches ``can0`` and the number 0 that BLF/ASC store, and also ``vcan0``), then ``default_bus``.
With ``only_explicit`` (a trace with a bus map) a channel the map does not name belongs to no bus: its
frames count as ``unknown_bus``.

Frames that do not match the mapping (``unknown_id``, ``unknown_bus``) are the sign of a wrong mapping;
:func:`mismatch_share` gives their share for the ``decode`` warning and threshold.
"""

from __future__ import annotations

import csv
import math
import pathlib
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TextIO

import can

from hil_gateway.can.config import CanConfig
from hil_gateway.traces.busmap import BusMap, config_for_map
from hil_gateway.traces.play import same_channel
from hil_gateway.traces.tracefile import trace_bus_map

if TYPE_CHECKING:
    from hil_gateway.can.codec import Codec, Decoded

UNMAPPED_BUS = "(unmapped)"  # not a bus name: the codec counts its frames as unknown_bus
MISMATCH_REASONS = ("unknown_id", "unknown_bus")
SIGNAL_COLUMNS = ("timestamp_s", "channel", "bus", "can_id", "frame", "kind", "device", "signal", "value")
BAD_COLUMNS = ("timestamp_s", "channel", "bus", "can_id", "extended", "dlc", "data", "reason")


@dataclass(frozen=True)
class BadFrame:
    """A frame the codec dropped, with the reason it counted (several reasons joined by ``+``)."""

    timestamp_s: float
    channel: str
    bus: str
    can_id: int
    extended: bool
    dlc: int
    data_hex: str
    reason: str

    def row(self) -> list[object]:
        can_id = f"{self.can_id:08X}" if self.extended else f"{self.can_id:03X}"
        return [
            f"{self.timestamp_s:.6f}",
            self.channel,
            self.bus,
            can_id,
            int(self.extended),
            self.dlc,
            self.data_hex,
            self.reason,
        ]


@dataclass
class DecodeStats:
    """Counts of one decode run.

    Attributes:
        frames: frames read from the trace.
        decoded: messages the codec returned (a fast packet of 5 frames counts once).
        pending: frames the codec kept without a result (fast-packet pieces before the last one).
        bad: dropped frames per reason.
        ignored: frames the codec ignored on purpose, per reason (``foreign_source``).
        per_kind: decoded messages per codec kind.
    """

    frames: int = 0
    decoded: int = 0
    pending: int = 0
    bad: Counter = field(default_factory=Counter)
    ignored: Counter = field(default_factory=Counter)
    per_kind: Counter = field(default_factory=Counter)


class ChannelMap:
    """Trace channel -> configured bus name (see module docstring)."""

    def __init__(
        self,
        bus_channels: Mapping[str, str],
        explicit: Mapping[object, str] | None = None,
        default_bus: str | None = None,
        only_explicit: bool = False,
    ) -> None:
        self.bus_channels = dict(bus_channels)
        self.explicit = dict(explicit or {})
        self.only_explicit = only_explicit
        for bus in self.explicit.values():
            if bus not in self.bus_channels:
                raise ValueError(
                    f"channel map names bus {bus!r}, not in the configuration {sorted(self.bus_channels)}"
                )
        if default_bus is not None and default_bus not in self.bus_channels:
            raise ValueError(
                f"default bus {default_bus!r} is not in the configuration {sorted(self.bus_channels)}"
            )
        self.default_bus = default_bus if default_bus is not None else next(iter(self.bus_channels))
        self._cache: dict[object, str] = {}

    def __call__(self, channel: object) -> str:
        try:
            return self._cache[channel]
        except (KeyError, TypeError):
            pass
        bus = None
        for rec, name in self.explicit.items():
            if rec is None or channel is None:
                hit = rec is None and channel is None
            elif self.only_explicit:  # a bus map names channels exactly
                hit = str(channel) == str(rec)
            else:
                hit = same_channel(channel, str(rec))
            if hit:
                bus = name
                break
        if bus is None and self.only_explicit:
            bus = UNMAPPED_BUS
        if bus is None and str(channel) in self.bus_channels:
            bus = str(channel)  # the demo records bus names ("drive", "leg") as channels
        if bus is None:
            for name, configured in self.bus_channels.items():
                if same_channel(channel, configured):
                    bus = name
                    break
        if bus is None:
            bus = self.default_bus
        try:
            self._cache[channel] = bus
        except TypeError:
            pass
        return bus


@dataclass(frozen=True)
class TraceBuses:
    """A trace's channels against the configuration (``trace_buses``).

    Attributes:
        can_cfg: the configuration with the buses as the trace's bus map recorded them
            (``busmap.config_for_map``), else the given one.
        channel_map: trace channel -> configured bus name.
        bus_map: the trace's bus map (None: a trace without one, or it was ignored).
    """

    can_cfg: CanConfig
    channel_map: ChannelMap
    bus_map: BusMap | None

    def wires(self) -> list[tuple[str, list[str]]]:
        """(trace channel, the configured bus names on it) per wire: the bus map's, else one per
        configured bus with its configured channel."""
        if self.bus_map is not None:
            return [(str(w.channel), list(w.buses)) for w in self.bus_map.wires]
        return [(str(b.channel), [n]) for n, b in self.can_cfg.buses.items()]


def trace_buses(
    trace: str | pathlib.Path,
    cfg: CanConfig,
    use_bus_map: bool = True,
    overrides: Iterable[tuple[str, str]] = (),
    default_bus: str | None = None,
) -> TraceBuses:
    """How to read ``trace`` with ``cfg``: its bus map (unless ``use_bus_map`` is off) retargets the
    buses and names its channels exactly; without one, channels match by the configured names. ``overrides``
    (recorded channel, bus) replace the map's entry for that channel; ``default_bus``: the bus of channels
    nothing else matches (with a bus map: the wire without a channel's, else none). TraceError if the bus
    map cannot be read, ValueError (BusMapError) if it or an override names an unknown bus."""
    bus_map = trace_bus_map(trace) if use_bus_map else None
    explicit: dict[object, str] = dict(overrides)
    default, only_explicit = default_bus, False
    if bus_map is not None:
        cfg, by_channel = config_for_map(cfg, bus_map)
        explicit = dict(by_channel)
        for ch, bus in overrides:
            if bus not in cfg.buses:
                raise ValueError(
                    f"--channel-map {ch}={bus}: no bus {bus!r} (configured: {', '.join(cfg.buses)})"
                )
            explicit = {k: v for k, v in explicit.items() if str(k) != ch}
            explicit[ch] = bus
        default = default_bus if default_bus else explicit.get(None)
        only_explicit = default is None
    channels = {name: str(b.channel) for name, b in cfg.buses.items()}
    channel_map = ChannelMap(channels, explicit=explicit, default_bus=default, only_explicit=only_explicit)
    return TraceBuses(cfg, channel_map, bus_map)


class TraceDecoder:
    """Feeds frames to a codec and tells, for each, what came out: a Decoded, nothing yet, or a bad frame."""

    def __init__(self, codec: Codec, channel_map: ChannelMap) -> None:
        self.codec = codec
        self.channel_map = channel_map
        self.stats = DecodeStats()
        self._errors = Counter(codec.errors)
        self._ignored = Counter(getattr(codec, "ignored", Counter()))

    def _new_counts(self, current: Counter, snapshot: Counter) -> Counter:
        diff = Counter({k: v - snapshot.get(k, 0) for k, v in current.items() if v > snapshot.get(k, 0)})
        snapshot.clear()
        snapshot.update(current)
        return diff

    def feed(self, msg: can.Message) -> tuple[str, Decoded | None, BadFrame | None]:
        """Decode one frame. Returns (bus, decoded or None, bad frame or None)."""
        self.stats.frames += 1
        bus = self.channel_map(msg.channel)
        n_err = self.codec.errors.total()
        ignored = getattr(self.codec, "ignored", None)
        n_ign = ignored.total() if ignored is not None else 0
        decoded = self.codec.decode(msg, bus)
        bad = None
        if self.codec.errors.total() != n_err:
            reasons = self._new_counts(self.codec.errors, self._errors)
            self.stats.bad.update(reasons)
            bad = BadFrame(
                timestamp_s=float(msg.timestamp),
                channel=str(msg.channel),
                bus=bus,
                can_id=int(msg.arbitration_id),
                extended=bool(msg.is_extended_id),
                dlc=int(msg.dlc),
                data_hex=bytes(msg.data or b"").hex().upper(),
                reason="+".join(sorted(reasons)),
            )
        if ignored is not None and ignored.total() != n_ign:
            self.stats.ignored.update(self._new_counts(ignored, self._ignored))
        if decoded is not None:
            self.stats.decoded += 1
            self.stats.per_kind[decoded.kind] += 1
        elif bad is None:
            self.stats.pending += 1
        return bus, decoded, bad


def mismatch_share(stats: DecodeStats) -> tuple[int, float]:
    """Frames that do not fit the bus mapping (unknown id on their bus, or a channel of no bus) and their
    share of all frames, percent."""
    n = sum(stats.bad.get(r, 0) for r in MISMATCH_REASONS)
    return n, (100.0 * n / stats.frames if stats.frames else 0.0)


def signal_rows(msg: can.Message, bus: str, d: Decoded) -> Iterator[list[object]]:
    """Long-format CSV rows (one per signal) of a decoded message."""
    can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    ts = f"{d.timestamp_s:.6f}"
    if not d.signals:
        yield [ts, str(msg.channel), bus, can_id, d.frame, d.kind, d.device, "", ""]
        return
    for name, value in d.signals.items():
        if isinstance(value, bool):
            text = str(int(value))
        elif isinstance(value, float):
            text = repr(value)
        else:
            text = str(value)
        yield [ts, str(msg.channel), bus, can_id, d.frame, d.kind, d.device, name, text]


def matches(pattern: str, device: str, signal: str) -> bool:
    """``--plot`` selector: ``SIGNAL`` (every device) or ``DEVICE.SIGNAL``; shell wildcards allowed."""
    from fnmatch import fnmatchcase

    if "." in pattern:
        dev_pat, sig_pat = pattern.rsplit(".", 1)
        return fnmatchcase(device, dev_pat) and fnmatchcase(signal, sig_pat)
    return fnmatchcase(signal, pattern)


@dataclass
class Series:
    """One plotted line: samples of a numeric signal of one device and kind."""

    t_s: list[float] = field(default_factory=list)
    value: list[float] = field(default_factory=list)


def decode_trace(
    messages: Iterable[can.Message],
    decoder: TraceDecoder,
    signals_out: TextIO | None,
    bad_out: TextIO | None,
    plot_patterns: list[str] | None = None,
    progress=None,
    messages_out=None,
    marks: dict[str, float] | None = None,
) -> dict[str, dict[tuple[str, str], Series]]:
    """Decode every frame; write signal rows and bad-frame rows as CSV; collect series for ``plot_patterns``;
    hand each decoded message to ``messages_out.add(bus, decoded)`` when given (the MCAP output).

    Returns {pattern: {(device, kind): Series}} with times relative to the first frame of the trace, s.
    ``marks`` (when given) gets ``mission_start_s``: the time of the gateway's first status frame in mode
    ``running`` (the start of the mission clock), relative to the first frame, s.
    """
    sig_writer = csv.writer(signals_out) if signals_out is not None else None
    bad_writer = csv.writer(bad_out) if bad_out is not None else None
    if sig_writer:
        sig_writer.writerow(SIGNAL_COLUMNS)
    if bad_writer:
        bad_writer.writerow(BAD_COLUMNS)
    patterns = plot_patterns or []
    series: dict[str, dict[tuple[str, str], Series]] = {p: {} for p in patterns}
    t0: float | None = None
    for msg in messages:
        if t0 is None:
            t0 = float(msg.timestamp)
        if progress is not None:
            progress.update()
        bus, decoded, bad = decoder.feed(msg)
        if bad is not None and bad_writer:
            bad_writer.writerow(bad.row())
        if decoded is None:
            continue
        if (
            marks is not None
            and "mission_start_s" not in marks
            and decoded.kind == "gateway_status"
            and decoded.signals.get("mode") == "running"
        ):
            marks["mission_start_s"] = decoded.timestamp_s - t0
        if sig_writer:
            sig_writer.writerows(signal_rows(msg, bus, decoded))
        if messages_out is not None:
            messages_out.add(bus, decoded)
        for pattern in patterns:
            for name, value in decoded.signals.items():
                if isinstance(value, str) or not matches(pattern, decoded.device, name):
                    continue
                v = float(value)
                if not math.isfinite(v):
                    continue
                s = series[pattern].setdefault((f"{decoded.device}.{name}", decoded.kind), Series())
                s.t_s.append(decoded.timestamp_s - t0)
                s.value.append(v)
    return series


def plot_series(
    series: dict[str, dict[tuple[str, str], Series]],
    out_dir,
    dpi: int = 110,
    mission_start_s: float | None = None,
) -> list:
    """One PNG per ``--plot`` pattern that matched a signal (one line per device signal and kind); the time
    axis is mission time (since ``mission_start_s``, the gateway's first ``running`` status, as the demo's
    plots) when known, else the time since the trace's first frame. Returns the files written."""
    import pathlib

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    t_off = mission_start_s if mission_start_s is not None else 0.0
    for pattern, lines in series.items():
        if not lines:
            continue
        fig, ax = plt.subplots(figsize=(9, 4.5))
        for (name, kind), s in sorted(lines.items()):
            ax.plot([t - t_off for t in s.t_s], s.value, label=f"{name} ({kind})", linewidth=1.0)
        ax.set_xlabel(
            "mission time (since the gateway reported running), s"
            if mission_start_s is not None
            else "time since trace start, s"
        )
        ax.set_ylabel(pattern)
        ax.set_title(pattern)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
        fig.tight_layout()
        safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in pattern)
        path = out / f"{safe}.png"
        fig.savefig(path, dpi=dpi)
        plt.close(fig)
        written.append(path)
    return written
