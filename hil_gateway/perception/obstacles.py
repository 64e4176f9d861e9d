"""From zenoh's threads to the control loop: thread-safe inboxes, the obstacle table, perception health.

Zenoh callbacks only ``put`` into an ``Inbox`` or a ``FairInbox`` (never blocking; a full inbox drops and
counts, per reason). The control loop drains them once per cycle (at most ``max_events_per_cycle``
obstacle messages, taken in turn from each source, so a flood from one source cannot starve another),
validates each message (``perception_schema``), rate-limits each obstacle id (at most
``max_events_per_id_per_s``, the excess counted), keeps the newest event per obstacle id (at most
``max_obstacles`` ids: more is a perception fault) and tells whether perception is healthy (liveliness
token present, no run of garbage). Everything it keeps is bounded.
"""

from __future__ import annotations

import queue
import threading
from collections import Counter, deque
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from hil_gateway.perception.schema import FreshnessLimits, ObstacleRejected, parse_obstacle_event
from hil_gateway.world.obstacles import ObstacleEvent

T = TypeVar("T")


MAX_SOURCES = 16  # FairInbox: distinct sources with a queue of their own; further ones share "other"
MAX_TOKENS = 64  # perception liveliness tokens tracked; further ones are counted and ignored


class Inbox(Generic[T]):
    """Bounded, thread-safe, non-blocking hand-over from foreign threads to the control loop.

    Attributes:
        rejected: reason -> items not stored: "full" (counted by ``put``), or what the producer counted
            with ``reject`` (e.g. "oversize": refused before anything was copied).
    """

    def __init__(self, maxsize: int = 256) -> None:
        self._q: queue.Queue[T] = queue.Queue(maxsize=maxsize)
        self.rejected: Counter = Counter()

    def put(self, item: T, source: Hashable = None) -> None:
        """Called on a zenoh thread: never blocks; when full, the item is dropped and counted.
        ``source`` is accepted for the FairInbox interface and not used."""
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.rejected["full"] += 1

    def reject(self, reason: str) -> None:
        """Count an item the producer refused before storing it."""
        self.rejected[reason] += 1

    def drain(self, limit: int | None = None) -> list[T]:
        """What arrived since the last call, oldest first, at most ``limit`` items (control loop thread)."""
        items: list[T] = []
        while limit is None or len(items) < limit:
            try:
                items.append(self._q.get_nowait())
            except queue.Empty:
                break
        return items

    @property
    def dropped(self) -> int:
        """Items not stored (every reason)."""
        return sum(self.rejected.values())


class FairInbox(Generic[T]):
    """A bounded inbox with one queue per source, drained in turn: a flooding source fills (and loses)
    only its own queue. At most MAX_SOURCES sources get a queue; later ones share the queue "other".

    Attributes:
        rejected: reason -> items not stored ("full", "oversize", ...).
        dropped_by_source: source -> items dropped because its queue was full.
    """

    def __init__(self, per_source: int = 128, max_sources: int = MAX_SOURCES) -> None:
        self.per_source = int(per_source)
        self.max_sources = int(max_sources)
        self._queues: dict[Hashable, deque[T]] = {}
        self._lock = threading.Lock()
        self._next = 0
        self.rejected: Counter = Counter()
        self.dropped_by_source: Counter = Counter()

    def put(self, item: T, source: Hashable = None) -> None:
        """Called on a zenoh thread: never blocks; a full queue drops the item (counted)."""
        with self._lock:
            q = self._queues.get(source)
            if q is None:
                if len(self._queues) >= self.max_sources:
                    source = "other"
                    q = self._queues.get(source)
                if q is None:
                    q = self._queues[source] = deque()
            if len(q) >= self.per_source:
                self.rejected["full"] += 1
                if source in self.dropped_by_source or len(self.dropped_by_source) < self.max_sources + 1:
                    self.dropped_by_source[source] += 1
                return
            q.append(item)

    def reject(self, reason: str) -> None:
        """Count an item the producer refused before storing it."""
        with self._lock:
            self.rejected[reason] += 1

    def drain(self, limit: int | None = None) -> list[T]:
        """At most ``limit`` items, one per source in turn (the turn order rotates between calls)."""
        out: list[T] = []
        with self._lock:
            keys = list(self._queues)
            if not keys:
                return out
            start = self._next % len(keys)
            order = keys[start:] + keys[:start]
            self._next += 1
            while order and (limit is None or len(out) < limit):
                for key in list(order):
                    q = self._queues[key]
                    if not q:
                        order.remove(key)
                        continue
                    out.append(q.popleft())
                    if limit is not None and len(out) >= limit:
                        break
            for key in [k for k, q in self._queues.items() if not q]:
                del self._queues[key]  # an idle source gives its slot back
        return out

    @property
    def dropped(self) -> int:
        """Items not stored (every reason)."""
        return sum(self.rejected.values())


@dataclass(frozen=True)
class PerceptionConfig:
    """How obstacle events are accepted and how long they are believed.

    Attributes:
        max_age_s: an event older than this on arrival is stale (counted, ignored), s.
        max_future_s: an event stamped further ahead than this is rejected, s.
        hold_s: an obstacle is dropped from the table when its newest event is older than this, s.
        max_consecutive_rejects: this many rejected messages in a row (no valid one between) mark
            perception as faulty, as if it had gone silent; the run is over after a valid message or
            ``hold_s`` without a rejected one (a perception node with nothing to report recovers too).
        max_events_per_id_per_s: events of one obstacle id accepted per second (a token bucket holding
            one second's worth); the excess is counted (``rate_limited``) and ignored. Default 20: twice
            a 10 Hz perception.
        max_obstacles: obstacle ids the table holds at once; an event of a new id beyond it is rejected
            (``table_full``, counted like garbage: more obstacles than that is a perception fault).
        max_events_per_cycle: obstacle messages taken from the inbox per control cycle (in turn per
            source); the rest waits in the bounded inbox.
    """

    max_age_s: float = 0.5
    max_future_s: float = 0.5
    hold_s: float = 1.0
    max_consecutive_rejects: int = 10
    max_events_per_id_per_s: float = 20.0
    max_obstacles: int = 64
    max_events_per_cycle: int = 64

    def __post_init__(self) -> None:
        if not (self.max_age_s > 0 and self.max_future_s >= 0 and self.hold_s > 0):
            raise ValueError("perception: max_age_s, hold_s must be > 0 and max_future_s >= 0")
        if self.max_consecutive_rejects < 1:
            raise ValueError("perception: max_consecutive_rejects must be >= 1")
        if not self.max_events_per_id_per_s > 0:
            raise ValueError("perception: max_events_per_id_per_s must be > 0")
        if self.max_obstacles < 1 or self.max_events_per_cycle < 1:
            raise ValueError("perception: max_obstacles and max_events_per_cycle must be >= 1")


@dataclass
class ObstacleTable:
    """Newest valid event per obstacle id, rejection counters and perception health.

    ``on_accept(event, now_s)``, when set, is called for every accepted event (the demo records them
    next to the CAN trace for ``hil-gateway replay-check``; now_s is the perception clock, s).
    """

    config: PerceptionConfig = field(default_factory=PerceptionConfig)
    rejected: Counter = field(default_factory=Counter)
    accepted: int = 0
    rate_limited: int = 0
    consecutive_rejects: int = 0
    tokens_ignored: int = 0
    _events: dict[str, ObstacleEvent] = field(default_factory=dict)
    _alive_tokens: set[str] = field(default_factory=set)
    _buckets: dict[str, tuple[float, float]] = field(default_factory=dict)  # id -> (tokens, at s)
    _last_reject_s: float | None = None
    on_accept: Callable[[ObstacleEvent, float], None] | None = None

    def _reject(self, exc: ObstacleRejected, errors: list[ObstacleRejected], now_s: float) -> None:
        self.rejected[exc.reason] += 1
        errors.append(exc)
        if exc.reason != "stale":  # late but well-formed messages are not garbage
            self.consecutive_rejects += 1
            self._last_reject_s = now_s

    def _take_token(self, ident: str, now_s: float) -> bool:
        """The id's token bucket (capacity: one second of events): True if this event may pass."""
        rate = self.config.max_events_per_id_per_s
        tokens, at = self._buckets.get(ident, (rate, now_s))
        tokens = min(rate, tokens + max(0.0, now_s - at) * rate)
        if tokens < 1.0:
            self._buckets[ident] = (tokens, now_s)
            return False
        self._buckets[ident] = (tokens - 1.0, now_s)
        return True

    def _bucket_room(self, ident: str, now_s: float) -> bool:
        """Room for the id's token bucket: at most 4 * max_obstacles ids; buckets that are full again (the
        id was quiet for a second) are forgotten first."""
        limit = 4 * self.config.max_obstacles
        if ident in self._buckets or len(self._buckets) < limit:
            return True
        rate = self.config.max_events_per_id_per_s
        for k in [k for k, (tk, t) in self._buckets.items() if tk + (now_s - t) * rate >= rate]:
            del self._buckets[k]
        return len(self._buckets) < limit

    def ingest(self, payloads: list[bytes], now_s: float) -> list[ObstacleRejected]:
        """Validate raw messages that arrived this cycle; return the rejections (already counted)."""
        limits = FreshnessLimits(self.config.max_age_s, self.config.max_future_s)
        errors: list[ObstacleRejected] = []
        if self._last_reject_s is not None and now_s - self._last_reject_s > self.config.hold_s:
            self.consecutive_rejects = 0  # no garbage for hold_s: the run is over
            self._last_reject_s = None
        for payload in payloads:
            try:
                ev = parse_obstacle_event(payload, now_s, limits)
            except ObstacleRejected as exc:
                self._reject(exc, errors, now_s)
                continue
            except Exception as exc:  # noqa: BLE001 - the parser is total; a bug must not stop the loop
                self._reject(ObstacleRejected("internal_error", type(exc).__name__), errors, now_s)
                continue
            if ev.id not in self._events and len(self._events) >= self.config.max_obstacles:
                self._reject(
                    ObstacleRejected("table_full", f"{self.config.max_obstacles} ids held"), errors, now_s
                )
                continue
            if not self._bucket_room(ev.id, now_s):
                self._reject(ObstacleRejected("table_full", "too many ids at once"), errors, now_s)
                continue
            if not self._take_token(ev.id, now_s):
                self.rate_limited += 1  # valid, but more often than any perception publishes: ignored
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
        """A perception liveliness token appeared (alive=True) or disappeared (at most MAX_TOKENS kept)."""
        if alive:
            if token_key not in self._alive_tokens and len(self._alive_tokens) >= MAX_TOKENS:
                self.tokens_ignored += 1
                return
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
