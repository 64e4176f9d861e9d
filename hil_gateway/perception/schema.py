"""Obstacle event JSON schema v1 (docs/perception.md): validation into ``ObstacleEvent`` and encoding.

A message is one UTF-8 JSON object::

    {"schema_version": 1, "id": "box-1", "stamp_s": 12.34, "s_m": 30.0, "lateral_m": 0.0,
     "width_m": 1.6, "height_m": 0.4, "length_m": 0.4, "kind": "box"}

Optional members (v1, default 0: a static obstacle): ``vel_s_mps`` and ``vel_lateral_mps``, the
obstacle's velocity along and across the path (left positive) at ``stamp_s``, m/s (a walking pedestrian).
Unknown extra members are ignored (forward compatibility inside version 1). Anything else that is
wrong raises ``ObstacleRejected`` with a short machine-readable ``reason`` the caller counts.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass

from hil_gateway.errors import HilError
from hil_gateway.world.obstacles import ObstacleEvent

SCHEMA_VERSION = 1
KINDS = ("box", "pedestrian", "vehicle", "wall", "unknown")  # documented; other lower-case names pass
_KIND_RE = re.compile(r"[a-z][a-z0-9_]{0,31}")
MAX_PAYLOAD_BYTES = 4096
MAX_ID_LEN = 64
# integers beyond this magnitude are out of range before any conversion (float() of a 310-digit integer
# raises OverflowError); every bound in _NUMBERS is far inside it
MAX_ABS_INT = 10**15

# member -> (lowest, highest) allowed value, SI units; bounds are inclusive, None means unbounded
_NUMBERS: dict[str, tuple[float | None, float | None]] = {
    "stamp_s": (None, None),
    "s_m": (-1.0e6, 1.0e6),
    "lateral_m": (-100.0, 100.0),
    "width_m": (0.0, 50.0),
    "height_m": (0.0, 20.0),
    "length_m": (0.0, 100.0),
}

# optional members (default 0.0), same rules as _NUMBERS
_OPTIONAL_NUMBERS: dict[str, tuple[float | None, float | None]] = {
    "vel_s_mps": (-20.0, 20.0),
    "vel_lateral_mps": (-20.0, 20.0),
}

# rejection reasons (counter keys)
REASONS = (
    "too_large",
    "bad_payload_type",
    "not_utf8",
    "not_json",
    "not_object",
    "bad_schema_version",
    "missing_field",
    "bad_type",
    "out_of_range",
    "bad_kind",
    "bad_id",
    "stale",
    "from_future",
    "table_full",  # obstacle table: more ids at once than it holds (perception.obstacles)
    "internal_error",  # obstacle table: the parser failed unexpectedly (a bug; counted, never raised)
)


class ObstacleRejected(HilError, ValueError):
    """A perception message that is not a valid, fresh schema-v1 obstacle event."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class FreshnessLimits:
    """How old (or how far ahead) an event's stamp may be relative to the receiver's clock.

    Attributes:
        max_age_s: events with ``now_s - stamp_s`` above this are stale, s.
        max_future_s: events stamped more than this ahead of ``now_s`` are rejected, s.
    """

    max_age_s: float = 0.5
    max_future_s: float = 0.5


def _number(obj: dict, key: str, bounds: dict | None = None) -> float:
    if key not in obj:
        raise ObstacleRejected("missing_field", key)
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ObstacleRejected("bad_type", f"{key} must be a number, got {type(v).__name__}")
    if isinstance(v, int) and not -MAX_ABS_INT <= v <= MAX_ABS_INT:
        raise ObstacleRejected("out_of_range", f"{key} is an integer of {len(str(abs(v)))} digits")
    v = float(v)
    lo, hi = (bounds or _NUMBERS)[key]
    if not math.isfinite(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ObstacleRejected("out_of_range", f"{key}={v!r} outside [{lo}, {hi}]")
    return v


def decode_json_text(payload: object, max_bytes: int) -> str:
    """The UTF-8 text of a message payload, size-capped before anything is parsed.

    Raises ``ObstacleRejected`` (reasons ``bad_payload_type``, ``too_large``, ``not_utf8``).
    """
    if isinstance(payload, str):
        size = len(payload)  # characters <= bytes: a longer string is certainly too large
        if size > max_bytes:
            raise ObstacleRejected("too_large", f"{size} characters > {max_bytes} bytes")
        return payload
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise ObstacleRejected("bad_payload_type", f"payload is {type(payload).__name__}")
    raw = bytes(payload)
    if len(raw) > max_bytes:
        raise ObstacleRejected("too_large", f"{len(raw)} bytes > {max_bytes}")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ObstacleRejected("not_utf8", str(exc)) from None


def parse_obstacle_event(
    payload: bytes | str, now_s: float, limits: FreshnessLimits = FreshnessLimits()
) -> ObstacleEvent:
    """Validate one schema-v1 message and return the event, or raise ``ObstacleRejected``.

    Args:
        payload: the zenoh sample's payload (UTF-8 JSON).
        now_s: the receiver's clock, s, in the same time base as the events' ``stamp_s``.
        limits: staleness limits.
    """
    text = decode_json_text(payload, MAX_PAYLOAD_BYTES)
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, int digit limit, deep nesting
        raise ObstacleRejected("not_json", str(exc)[:200]) from None
    if not isinstance(obj, dict):
        raise ObstacleRejected("not_object", f"top level is {type(obj).__name__}")
    version = obj.get("schema_version")
    if version is None:
        raise ObstacleRejected("missing_field", "schema_version")
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise ObstacleRejected("bad_schema_version", f"{version!r} (this gateway reads {SCHEMA_VERSION})")
    if "id" not in obj:
        raise ObstacleRejected("missing_field", "id")
    ident = obj["id"]
    if not isinstance(ident, str) or not (0 < len(ident) <= MAX_ID_LEN) or not ident.isprintable():
        raise ObstacleRejected("bad_id", f"id must be a printable string of 1..{MAX_ID_LEN} characters")
    values = {key: _number(obj, key) for key in _NUMBERS}
    for key in _OPTIONAL_NUMBERS:
        values[key] = _number(obj, key, _OPTIONAL_NUMBERS) if key in obj else 0.0
    if values["width_m"] <= 0.0 or values["length_m"] <= 0.0:
        raise ObstacleRejected("out_of_range", "width_m and length_m must be > 0")
    kind = obj.get("kind", "unknown")
    if not isinstance(kind, str) or not _KIND_RE.fullmatch(kind):
        raise ObstacleRejected("bad_kind", f"{kind!r} is not a lower-case name [a-z][a-z0-9_]{{0,31}}")
    age = now_s - values["stamp_s"]
    if age > limits.max_age_s:
        raise ObstacleRejected("stale", f"stamp {age:.3f} s old > {limits.max_age_s} s")
    if -age > limits.max_future_s:
        raise ObstacleRejected("from_future", f"stamp {-age:.3f} s ahead > {limits.max_future_s} s")
    return ObstacleEvent(id=ident, kind=kind, **values)


def encode_obstacle_event(event: ObstacleEvent) -> bytes:
    """Encode an event as a schema-v1 message (what a perception node publishes)."""
    obj = {
        "schema_version": SCHEMA_VERSION,
        "id": event.id,
        "stamp_s": float(event.stamp_s),
        "s_m": float(event.s_m),
        "lateral_m": float(event.lateral_m),
        "width_m": float(event.width_m),
        "height_m": float(event.height_m),
        "length_m": float(event.length_m),
        "kind": event.kind,
    }
    for key in _OPTIONAL_NUMBERS:  # only a moving obstacle carries them (older readers ignore them)
        v = float(getattr(event, key, 0.0))
        if v != 0.0:
            obj[key] = v
    return json.dumps(obj, separators=(",", ":")).encode("utf-8")
