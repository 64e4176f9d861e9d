"""The obstacle events a gateway accepted, recorded next to its CAN trace, and their replay (docs/traces.md).

Obstacle events reach the gateway over zenoh, so a CAN trace does not have them. The demo writes every
event the gateway accepted (``CycleRecord.accepted_obstacles``) into ``obstacle_events.jsonl`` (one JSON
object per line)::

    {"cycle": 321, "t_s": 6.86, "mission_t_s": 6.46, "clock_s": 6.86,
     "event": {"schema_version": 1, "id": "box1", "stamp_s": 6.76, "s_m": 12.0, ...}}

``cycle`` is the gateway cycle (0 = first SYNC of the trace) whose controller step first saw the event,
``t_s`` the gateway clock and ``mission_t_s`` the mission time of that cycle, ``clock_s`` the perception
clock the event was validated against (all s) and ``event`` the event in perception schema v1
(``perception_schema.encode_obstacle_event``). ``hil-gateway replay-check`` puts each event, re-encoded
as the schema-v1 message, into the replayed gateway's obstacle inbox at its cycle (``ReplayPerception``):
the gateway validates and uses it exactly as it did a zenoh sample.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from hil_gateway.errors import HilError
from hil_gateway.perception.obstacles import Inbox
from hil_gateway.perception.schema import (
    FreshnessLimits,
    ObstacleRejected,
    encode_obstacle_event,
    parse_obstacle_event,
)
from hil_gateway.service.record import AcceptedObstacle, CycleRecord

EVENTS_NAME = "obstacle_events.jsonl"


class ObstacleLogError(HilError, ValueError):
    """A malformed obstacle events file (the message names the line)."""


@dataclass(frozen=True)
class RecordedEvent:
    """One accepted obstacle event of a recorded run (times in s; ``payload`` is the schema-v1 message)."""

    cycle: int
    t_s: float
    mission_t_s: float
    clock_s: float
    payload: bytes


class ObstacleEventLog:
    """Writes the events a live gateway accepts: a gateway hook (``gateway.add_hook(log)``) that writes
    each ``CycleRecord``'s accepted obstacle events with the record's cycle, clock and mission time.

    Args:
        path: the JSON-lines file to write (truncated).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._file: TextIO | None = open(self.path, "w", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self.written = 0
        self.errors: Counter = Counter()

    def __call__(self, record: CycleRecord) -> None:
        """Record the cycle's accepted events; a write error is counted, never raised into the loop."""
        for accepted in record.accepted_obstacles:
            self.write(record, accepted)

    def write(self, record: CycleRecord, accepted: AcceptedObstacle) -> None:
        """Write one accepted event of ``record`` (the cycle whose controller step saw it first)."""
        line = {
            "cycle": int(record.cycle),
            "t_s": float(record.t_s),
            "mission_t_s": float(record.mission_t_s),
            "clock_s": float(accepted.clock_s),
            "event": json.loads(encode_obstacle_event(accepted.event)),
        }
        if self._file is None:
            self.errors["closed"] += 1
            return
        try:
            self._file.write(json.dumps(line, separators=(",", ":")) + "\n")
            self._file.flush()
            self.written += 1
        except (OSError, ValueError):
            self.errors["write"] += 1

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _number(obj: dict, key: str, lineno: int) -> float:
    v = obj.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise ObstacleLogError(f"line {lineno}: {key!r} must be a finite number, got {v!r}")
    return float(v)


def read_obstacle_events(path: Path) -> list[RecordedEvent]:
    """Read an ``obstacle_events.jsonl``; ObstacleLogError (line number, reason) if malformed.

    Each ``event`` must be a valid schema-v1 event (checked with the gateway's own parser, without the
    freshness test, which the replayed gateway applies at its cycle).
    """
    out: list[RecordedEvent] = []
    no_freshness = FreshnessLimits(max_age_s=math.inf, max_future_s=math.inf)
    with open(path, encoding="utf-8") as f:
        for lineno, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ObstacleLogError(f"line {lineno}: not JSON ({exc})") from None
            if not isinstance(obj, dict) or not isinstance(obj.get("event"), dict):
                raise ObstacleLogError(f"line {lineno}: expected an object with an 'event' object")
            cycle = obj.get("cycle")
            if isinstance(cycle, bool) or not isinstance(cycle, int) or cycle < 0:
                raise ObstacleLogError(f"line {lineno}: 'cycle' must be an integer >= 0, got {cycle!r}")
            payload = json.dumps(obj["event"], separators=(",", ":")).encode("utf-8")
            try:
                ev = parse_obstacle_event(payload, 0.0, no_freshness)
            except ObstacleRejected as exc:
                raise ObstacleLogError(f"line {lineno}: bad obstacle event: {exc}") from None
            out.append(
                RecordedEvent(
                    cycle=cycle,
                    t_s=_number(obj, "t_s", lineno),
                    mission_t_s=_number(obj, "mission_t_s", lineno),
                    clock_s=_number(obj, "clock_s", lineno),
                    payload=encode_obstacle_event(ev),
                )
            )
    return out


class ReplayPerception:
    """Stands in for the gateway's zenoh link in a replay: the recorded events arrive at their cycle.

    Has what ``Gateway.poll_zenoh`` and ``publish_status`` use of ``GatewayZenoh`` (the obstacle,
    liveliness and command inboxes; a status publisher that drops the status), so the events go through
    the live code path: inbox -> ``ObstacleTable.ingest`` (schema-v1 validation, freshness against the
    gateway's perception clock) -> ``visible`` -> ``controller.step``.
    """

    def __init__(self, events: list[RecordedEvent]) -> None:
        self.obstacles: Inbox[bytes] = Inbox(maxsize=0)  # unbounded: a replay never drops
        self.liveliness: Inbox[tuple[str, bool]] = Inbox()
        self.commands: Inbox[bytes] = Inbox()
        self._by_cycle: dict[int, list[RecordedEvent]] = {}
        for ev in events:
            self._by_cycle.setdefault(ev.cycle, []).append(ev)
        self.total = len(events)
        self.fed = 0

    def load(self, cycle: int) -> None:
        """Queue the events the recorded gateway received in ``cycle`` (called before ``gateway.cycle``)."""
        for ev in self._by_cycle.get(cycle, []):
            self.obstacles.put(ev.payload)
            self.fed += 1

    def clock_offset_s(self) -> float:
        """Perception clock minus gateway clock of the first recorded event, s (0 without events)."""
        first = min(
            (ev for evs in self._by_cycle.values() for ev in evs), key=lambda e: e.cycle, default=None
        )
        return first.clock_s - first.t_s if first is not None else 0.0

    def publish_status(self, status: dict) -> None:
        """Replays publish nothing."""
