"""From zenoh's threads to the control loop: a thread-safe inbox, the obstacle table, perception health.

Zenoh callbacks only ``put`` into an ``Inbox`` (never blocking; a full inbox drops and counts). The control
loop drains it once per cycle, validates each message (``perception_schema``), keeps the newest event
per obstacle id and tells whether perception is healthy (liveliness token present, no run of garbage).
"""

from __future__ import annotations

import queue
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from hil_gateway.perception.schema import FreshnessLimits, ObstacleRejected, parse_obstacle_event
from hil_gateway.world.obstacles import ObstacleEvent

T = TypeVar("T")


class Inbox(Generic[T]):
    """Bounded, thread-safe, non-blocking hand-over from foreign threads to the control loop."""

    def __init__(self, maxsize: int = 256) -> None:
        self._q: queue.Queue[T] = queue.Queue(maxsize=maxsize)
        self._dropped = 0

    def put(self, item: T) -> None:
        """Called on a zenoh thread: never blocks; when full, the item is dropped and counted."""
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self._dropped += 1

    def drain(self) -> list[T]:
        """Everything that arrived since the last call (control loop thread)."""
        items: list[T] = []
        while True:
            try:
                items.append(self._q.get_nowait())
            except queue.Empty:
                return items

    @property
    def dropped(self) -> int:
        """Items dropped because the inbox was full."""
        return self._dropped


@dataclass(frozen=True)
class PerceptionConfig:
    """How obstacle events are accepted and how long they are believed.

    Attributes:
        max_age_s: an event older than this on arrival is stale (counted, ignored), s.
        max_future_s: an event stamped further ahead than this is rejected, s.
        hold_s: an obstacle is dropped from the table when its newest event is older than this, s.
        max_consecutive_rejects: this many rejected messages in a row (no valid one between) mark
            perception as faulty, as if it had gone silent.
    """

    max_age_s: float = 0.5
    max_future_s: float = 0.5
    hold_s: float = 1.0
    max_consecutive_rejects: int = 10

    def __post_init__(self) -> None:
        if not (self.max_age_s > 0 and self.max_future_s >= 0 and self.hold_s > 0):
            raise ValueError("perception: max_age_s, hold_s must be > 0 and max_future_s >= 0")
        if self.max_consecutive_rejects < 1:
            raise ValueError("perception: max_consecutive_rejects must be >= 1")


@dataclass
class ObstacleTable:
    """Newest valid event per obstacle id, rejection counters and perception health.

    ``on_accept(event, now_s)``, when set, is called for every accepted event (the demo records them
    next to the CAN trace for ``hil-gateway replay-check``; now_s is the perception clock, s).
    """

    config: PerceptionConfig = field(default_factory=PerceptionConfig)
    rejected: Counter = field(default_factory=Counter)
    accepted: int = 0
    consecutive_rejects: int = 0
    _events: dict[str, ObstacleEvent] = field(default_factory=dict)
    _alive_tokens: set[str] = field(default_factory=set)
    on_accept: Callable[[ObstacleEvent, float], None] | None = None

    def ingest(self, payloads: list[bytes], now_s: float) -> list[ObstacleRejected]:
        """Validate raw messages that arrived this cycle; return the rejections (already counted)."""
        limits = FreshnessLimits(self.config.max_age_s, self.config.max_future_s)
        errors: list[ObstacleRejected] = []
        for payload in payloads:
            try:
                ev = parse_obstacle_event(payload, now_s, limits)
            except ObstacleRejected as exc:
                self.rejected[exc.reason] += 1
                errors.append(exc)
                if exc.reason != "stale":  # late but well-formed messages are not garbage
                    self.consecutive_rejects += 1
                continue
            self.accepted += 1
            self.consecutive_rejects = 0
            if self.on_accept is not None:
                self.on_accept(ev, now_s)
            old = self._events.get(ev.id)
            if old is None or ev.stamp_s >= old.stamp_s:
                self._events[ev.id] = ev
        return errors

    def liveliness(self, token_key: str, alive: bool) -> None:
        """A perception liveliness token appeared (alive=True) or disappeared."""
        if alive:
            self._alive_tokens.add(token_key)
        else:
            self._alive_tokens.discard(token_key)

    @property
    def perception_alive(self) -> bool:
        """At least one perception liveliness token is present."""
        return bool(self._alive_tokens)

    @property
    def perception_ok(self) -> bool:
        """Alive, and not publishing a run of garbage."""
        return self.perception_alive and self.consecutive_rejects < self.config.max_consecutive_rejects

    def visible(self, now_s: float) -> list[ObstacleEvent]:
        """Obstacles whose newest event is at most ``hold_s`` old, ordered by s_m; older ones are dropped."""
        for key in [k for k, ev in self._events.items() if now_s - ev.stamp_s > self.config.hold_s]:
            del self._events[key]
        return sorted(self._events.values(), key=lambda ev: ev.s_m)
