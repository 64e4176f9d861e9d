"""CAN monitoring: frames on the gateway's buses that no healthy robot produces (docs/service.md).

Every decoded frame passes ``CanMonitor.on_frame``. What is watched, per kind:

=====================  ===========================================================================
kind                   what
=====================  ===========================================================================
``duplicate_producer`` two or more frames of the same TPDO (drive status / motion, cylinder status)
                       in one control period (counted): a second node (or a spoofer) produces that
                       COB-ID. The cause: ``duplicate_limit`` or more frames of the stream within
                       ``duplicate_window_s`` that answer no SYNC. A producer answers each SYNC once,
                       so each SYNC sent is owed one frame; a frame pays one owed SYNC, and a frame
                       when none is owed is an extra. Late answers (a stalled node, a loaded bus)
                       bunched with later ones pay what was owed and are no extra. What a stream
                       may be owed is capped at ``duplicate_credit_max`` SYNCs, so a silent stream
                       earns no more credit against a later spoofer
``foreign_nmt``        an NMT command frame: the gateway is the only NMT master, and it never
                       receives its own frames
``foreign_master``     SYNC, drive / cylinder RPDOs or the GATEWAY_STATUS frame from someone else, or
                       an SDO request to a node while the gateway runs (someone reconfiguring a drive:
                       its commissioning is over before the first cycle)
``emcy``               an EMCY frame (code and node counted; code 0x0000 "error reset" is counted
                       apart and is never a cause)
=====================  ===========================================================================

Each kind is counted and published in the status; its reaction (``[service.can_monitor]``) is "count"
(only that) or "safe_stop" (the kind becomes a safe-stop cause ``can:<kind>:<what>``: for an event, in
the cycle that saw it; for duplicates, while the excess over the SYNCs lasts in the window).
Everything kept is bounded: rings of the newest events, counters with a bounded set of keys.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field, fields
from typing import Any

REACTIONS = ("count", "safe_stop")
KINDS = ("duplicate_producer", "foreign_nmt", "foreign_master", "emcy")
FOREIGN_MASTER_KINDS = ("sync", "drive_command", "cylinder_command", "gateway_status", "sdo_request")
MAX_KEYS = 512  # distinct (node, code) keys counted; beyond, EMCY frames are counted under (node, -1)
KEPT = 64  # newest NMT / foreign-master / duplicate events kept in full
EMCY_KEPT = 256  # newest EMCY frames kept in full; every one is counted per (device, code)
MAX_WINDOW = 512  # duplicate rule: newest extra-frame times kept per stream (the 1 s window: 50)


def tpdo_stream(kind: str, device: str) -> str | None:
    """The feedback stream a TPDO belongs to (service.feedback.stream_names), None for other frames."""
    if kind == "drive_status":
        return f"{device}.status"
    if kind == "drive_motion":
        return f"{device}.motion"
    if kind == "cylinder_status":
        return device
    return None


@dataclass(frozen=True)
class CanMonitorConfig:
    """``[service.can_monitor]``: the reaction per kind ("count" or "safe_stop") and the duplicate rule.

    Attributes:
        duplicate_producer, foreign_nmt, foreign_master, emcy: reaction to that kind (module docstring).
            Defaults: safe_stop for the three that mean someone else drives or impersonates a node on
            the bus, count for EMCY (a node's fault already stops the robot through its statusword).
        duplicate_limit: extra frames of one stream (frames when no SYNC is owed), within
            ``duplicate_window_s``, that make the duplicate_producer cause (a spoofer answering every
            SYNC of a stream that answers on time: detected after this many periods).
        duplicate_window_s: the window of that rule, s.
        duplicate_credit_max: at most this many SYNCs a stream may be owed (answers up to this many
            periods late are late, not extra; a stream silent for longer earns no more credit).
    """

    duplicate_producer: str = "safe_stop"
    foreign_nmt: str = "safe_stop"
    foreign_master: str = "safe_stop"
    emcy: str = "count"
    duplicate_limit: int = 3
    duplicate_window_s: float = 1.0
    duplicate_credit_max: int = 10

    def __post_init__(self) -> None:
        for kind in KINDS:
            if getattr(self, kind) not in REACTIONS:
                raise ValueError(
                    f"can_monitor: {kind} must be one of {REACTIONS}, got {getattr(self, kind)!r}"
                )
        if not (isinstance(self.duplicate_limit, int) and self.duplicate_limit >= 1):
            raise ValueError("can_monitor: duplicate_limit must be an integer >= 1")
        if not (math.isfinite(self.duplicate_window_s) and 0 < self.duplicate_window_s <= 5.0):
            raise ValueError("can_monitor: duplicate_window_s must be in (0, 5] s")
        if not (isinstance(self.duplicate_credit_max, int) and self.duplicate_credit_max >= 1):
            raise ValueError("can_monitor: duplicate_credit_max must be an integer >= 1")


@dataclass
class CanMonitor:
    """Counts what ``on_frame`` saw; ``causes`` gives the safe-stop causes of the current period.

    Attributes:
        duplicates: stream -> frames beyond the first in a period.
        foreign_nmt: NMT frames received. foreign_master: frame kind -> frames from another master.
        emcy: (cycle clock s, device, error code) of the newest EMCY frames (a ring).
        emcy_counts: (device, error code) -> EMCY frames (code -1: keys beyond MAX_KEYS).
        events: (cycle clock s, kind, what) of the newest NMT / foreign-master / duplicate events.
    """

    config: CanMonitorConfig = field(default_factory=CanMonitorConfig)
    duplicates: Counter = field(default_factory=Counter)
    foreign_nmt: int = 0
    foreign_master: Counter = field(default_factory=Counter)
    emcy: deque = field(default_factory=lambda: deque(maxlen=EMCY_KEPT))
    emcy_counts: Counter = field(default_factory=Counter)
    events: deque = field(default_factory=lambda: deque(maxlen=KEPT))
    _period: Counter = field(default_factory=Counter)
    _syncs: int = 0  # SYNCs sent (periods started)
    _owed: dict[str, tuple[int, int]] = field(default_factory=dict)  # stream -> (owed, at _syncs)
    _extra: dict[str, deque] = field(default_factory=dict)  # stream -> cycle clock of its newest extras
    _now_causes: set[str] = field(default_factory=set)

    def start_period(self, now_s: float) -> None:
        """A new control period begins (``now_s``: its cycle clock, s; its SYNC follows): per-period counts
        and event causes restart."""
        self._period.clear()
        self._now_causes = set()
        self._syncs += 1

    def _react(self, kind: str, cause: str) -> None:
        if getattr(self.config, kind) == "safe_stop":
            self._now_causes.add(cause)

    def on_frame(self, kind: str, device: str, signals: dict[str, Any], now_s: float) -> None:
        """One decoded frame (codec ``Decoded`` kind, device, signals) at cycle clock ``now_s``."""
        stream = tpdo_stream(kind, device)
        if stream is not None:
            self._period[stream] += 1
            self._pay(stream, now_s)
            if self._period[stream] >= 2:
                self.duplicates[stream] += 1
                if self._period[stream] == 2:  # the first duplicate of this period
                    self.events.append((now_s, "duplicate_producer", stream))
        elif kind == "nmt":
            self.foreign_nmt += 1
            what = f"cmd{int(signals.get('command', -1))}:node{int(signals.get('target_node', -1))}"
            self.events.append((now_s, "foreign_nmt", what))
            self._react("foreign_nmt", "can:foreign_nmt")
        elif kind in FOREIGN_MASTER_KINDS:
            self.foreign_master[kind] += 1
            self.events.append((now_s, "foreign_master", kind))
            self._react("foreign_master", f"can:foreign_master:{kind}")
        elif kind == "emcy":
            code = int(signals.get("error_code", -1))
            self.emcy.append((now_s, device, code))
            key = (device, code)
            if key not in self.emcy_counts and len(self.emcy_counts) >= MAX_KEYS:
                key = (device, -1)
            self.emcy_counts[key] += 1
            if code != 0:
                self._react("emcy", f"can:emcy:{device}")

    def causes(self, now_s: float) -> list[str]:
        """The safe-stop causes now (only kinds whose reaction is safe_stop)."""
        out = set(self._now_causes)
        if self.config.duplicate_producer == "safe_stop":
            for stream in self._extra:
                if self.excess(stream, now_s) >= self.config.duplicate_limit:
                    out.add(f"can:duplicate_producer:{stream}")
        return sorted(out)

    def _pay(self, stream: str, now_s: float) -> None:
        """A frame of ``stream``: it pays one owed SYNC, or it is an extra (module docstring)."""
        owed, at = self._owed.get(stream, (0, 0))
        owed = min(owed + self._syncs - at, self.config.duplicate_credit_max)
        if owed > 0:
            owed -= 1
        else:
            self._extra.setdefault(stream, deque(maxlen=MAX_WINDOW)).append(now_s)
        self._owed[stream] = (owed, self._syncs)

    def excess(self, stream: str, now_s: float) -> int:
        """Extra frames of ``stream`` (no SYNC owed) within the last ``duplicate_window_s``."""
        extra = self._extra.get(stream)
        if not extra:
            return 0
        t0 = now_s - self.config.duplicate_window_s
        while extra and extra[0] <= t0:  # older than the window: never counted again
            extra.popleft()
        return len(extra)

    def summary(self) -> dict[str, Any]:
        """Counts for the status message (bounded: per stream, per frame kind, per node)."""
        by_node: Counter = Counter()
        for (dev, code), n in self.emcy_counts.items():
            if code != 0:
                by_node[dev] += n
        resets = sum(n for (_dev, code), n in self.emcy_counts.items() if code == 0)
        return {
            "duplicate_producer": dict(self.duplicates),
            "foreign_nmt": self.foreign_nmt,
            "foreign_master": dict(self.foreign_master),
            "emcy": {
                "frames": sum(by_node.values()),
                "resets": resets,
                "by_node": dict(by_node),
                "latest": [[t, dev, f"0x{code & 0xFFFF:04X}"] for t, dev, code in list(self.emcy)[-8:]],
            },
            "reactions": {
                f.name: getattr(self.config, f.name) for f in fields(self.config) if f.name in KINDS
            },
        }
