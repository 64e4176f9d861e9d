"""Every zenoh input parser is total: malformed messages end in the parser's own rejection, nothing else.

The attacks of the fault campaign (huge integers, deep nesting, huge strings, invalid UTF-8, wrong payload
types) as explicit cases, then hypothesis over JSON-like values and raw bytes. A counter of outcomes is
printed so the run reports how many inputs of each kind were tried.
"""

from __future__ import annotations

import json
import random
from collections import Counter

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil_gateway.perception.schema import MAX_PAYLOAD_BYTES, ObstacleRejected, parse_obstacle_event
from hil_gateway.perception.zenoh_link import MAX_COMMAND_BYTES, parse_command

VALID = {
    "schema_version": 1,
    "id": "box-1",
    "stamp_s": 10.0,
    "s_m": 30.0,
    "lateral_m": 0.0,
    "width_m": 1.6,
    "height_m": 0.4,
    "length_m": 0.4,
    "kind": "box",
}


def _event(**over: object) -> bytes:
    return json.dumps({**VALID, **over}).encode()


ATTACKS: list[tuple[str, object, str]] = [
    ("310-digit integer", _event(width_m=10**310), "out_of_range"),
    ("huge negative integer", _event(s_m=-(10**400)), "out_of_range"),
    ("integer stamp beyond float", _event(stamp_s=10**300), "out_of_range"),
    ("deep nesting", b"[" * 100_000, "too_large"),
    ("deep nesting under the cap", b"[" * (MAX_PAYLOAD_BYTES - 1), "not_json"),
    ("huge string", b'"' + b"a" * 2_000_000 + b'"', "too_large"),
    ("invalid utf-8", b"\xff\xfe{" + b"\x80" * 10, "not_utf8"),
    ("NaN", b'{"schema_version": 1, "id": "a", "stamp_s": NaN}', "out_of_range"),
    ("Infinity width", _event(width_m=float("inf")), "out_of_range"),
    ("None payload", None, "bad_payload_type"),
    ("int payload", 12345, "bad_payload_type"),
    ("dict payload", {"id": 1}, "bad_payload_type"),
    ("long str payload", "x" * (MAX_PAYLOAD_BYTES + 1), "too_large"),
    ("4000-digit top-level integer", b"1" * 4000, "not_object"),
]


@pytest.mark.parametrize(("name", "payload", "reason"), ATTACKS, ids=[a[0] for a in ATTACKS])
def test_obstacle_attacks_are_rejected_with_their_reason(name: str, payload: object, reason: str) -> None:
    with pytest.raises(ObstacleRejected) as exc:
        parse_obstacle_event(payload, now_s=10.0)  # type: ignore[arg-type]
    assert exc.value.reason == reason, name


COMMAND_ATTACKS: list[object] = [
    b"[" * 100_000,
    b"[" * (MAX_COMMAND_BYTES - 1),
    b'{"command": ' + b"9" * 900 + b"}",
    json.dumps({"command": 10**310}).encode(),
    b"\xff\xff",
    None,
    42,
    "x" * (MAX_COMMAND_BYTES + 1),
    json.dumps({"command": ["resume"]}).encode(),
    json.dumps({"command": {"resume": 1}}).encode(),
    b'{"command": "resume"' + b" " * 2000 + b"}",
]


@pytest.mark.parametrize("payload", COMMAND_ATTACKS, ids=range(len(COMMAND_ATTACKS)))
def test_command_attacks_are_value_errors(payload: object) -> None:
    with pytest.raises(ValueError):
        parse_command(payload)  # type: ignore[arg-type]


def test_valid_command_still_parses() -> None:
    assert parse_command(b'{"command": "resume"}') == "resume"
    assert parse_command('{"command": "stop"}') == "stop"


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**400), max_value=10**400)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=50),
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=12), children, max_size=6)
    ),
    max_leaves=30,
)


@settings(max_examples=1500, deadline=None)
@given(st.one_of(json_values, st.fixed_dictionaries({k: json_values for k in VALID})))
def test_fuzzed_json_values_never_escape(obj: object) -> None:
    try:
        payload = json.dumps(obj).encode()
    except (ValueError, OverflowError):
        return
    try:
        parse_obstacle_event(payload, now_s=10.0)
    except ObstacleRejected:
        pass
    try:
        parse_command(payload)
    except ValueError:
        pass


@settings(max_examples=1500, deadline=None)
@given(st.binary(max_size=6000))
def test_fuzzed_bytes_never_escape(raw: bytes) -> None:
    try:
        parse_obstacle_event(raw, now_s=10.0)
    except ObstacleRejected:
        pass
    try:
        parse_command(raw)
    except ValueError:
        pass


def _mutations(rng: random.Random) -> bytes | str | object:
    """One message of the campaign's kinds: valid, mutated field, huge int, nesting, junk, wrong type."""
    kind = rng.randrange(8)
    if kind == 0:
        return _event(id=f"o{rng.randrange(1000)}", s_m=rng.uniform(0, 100))
    if kind == 1:
        key = rng.choice(list(VALID))
        bad = rng.choice([None, True, "x" * rng.randrange(100), [], {}, 10 ** rng.randrange(1, 400), -1e308])
        return _event(**{key: bad})
    if kind == 2:
        return b"[" * rng.randrange(1, 200_000)
    if kind == 3:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300)))
    if kind == 4:
        return json.dumps({"command": rng.choice(["resume", "stop", "go", 1, None, [1] * 50])}).encode()
    if kind == 5:
        return rng.choice([None, 1, 2.5, object(), ["a"], {"b": 1}])
    if kind == 6:
        raw = bytearray(_event())
        for _ in range(rng.randrange(1, 8)):
            raw[rng.randrange(len(raw))] = rng.randrange(256)
        return bytes(raw)
    return "{" * rng.randrange(1, 5000) + "}" * rng.randrange(1, 5000)


def test_ten_thousand_campaign_messages_cause_no_exception() -> None:
    """10^4 messages of every attack kind into both parsers: only their own rejections, counted."""
    rng = random.Random(14)
    outcomes: Counter[str] = Counter()
    escaped: list[str] = []
    n = 10_000
    for _ in range(n):
        msg = _mutations(rng)
        try:
            parse_obstacle_event(msg, now_s=10.0)  # type: ignore[arg-type]
            outcomes["obstacle:accepted"] += 1
        except ObstacleRejected as exc:
            outcomes[f"obstacle:{exc.reason}"] += 1
        except Exception as exc:  # noqa: BLE001 - what the test looks for
            escaped.append(f"obstacle {type(exc).__name__}: {exc}"[:200])
        try:
            outcomes[f"command:{parse_command(msg)}"] += 1  # type: ignore[arg-type]
        except ValueError:
            outcomes["command:rejected"] += 1
        except Exception as exc:  # noqa: BLE001
            escaped.append(f"command {type(exc).__name__}: {exc}"[:200])
    print(f"zenoh parser campaign, {n} messages:", dict(sorted(outcomes.items())))
    assert not escaped, escaped[:5]
    assert sum(v for k, v in outcomes.items() if k.startswith("obstacle:")) == n
    assert outcomes["obstacle:accepted"] > 0 and outcomes["command:resume"] > 0
