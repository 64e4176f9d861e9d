"""Obstacle event schema v1 (docs/perception.md): valid events pass, every kind of garbage is rejected."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil_gateway.perception.schema import (
    REASONS,
    FreshnessLimits,
    ObstacleRejected,
    encode_obstacle_event,
    parse_obstacle_event,
)
from hil_gateway.world.obstacles import ObstacleEvent

GOOD = {
    "schema_version": 1,
    "id": "box-1",
    "stamp_s": 10.0,
    "s_m": 30.0,
    "lateral_m": -0.2,
    "width_m": 1.6,
    "height_m": 0.4,
    "length_m": 0.4,
    "kind": "box",
}


def _msg(**changes) -> bytes:
    obj = dict(GOOD)
    for k, v in changes.items():
        if v is ...:
            del obj[k]
        else:
            obj[k] = v
    return json.dumps(obj).encode()


def test_valid_event_parses_to_obstacle_event():
    ev = parse_obstacle_event(_msg(), now_s=10.1)
    assert ev == ObstacleEvent("box-1", 10.0, 30.0, -0.2, 1.6, 0.4, 0.4, "box")


def test_kind_defaults_to_unknown_and_extra_members_are_ignored():
    ev = parse_obstacle_event(_msg(kind=..., confidence=0.9), now_s=10.0)
    assert ev.kind == "unknown"


def test_encode_then_parse_round_trips():
    ev = ObstacleEvent("ped", 3.25, 101.5, 1.0, 0.6, 1.65, 0.4, "pedestrian")
    assert parse_obstacle_event(encode_obstacle_event(ev), now_s=3.3) == ev


def test_optional_velocity_members_default_to_zero_and_round_trip():
    assert parse_obstacle_event(_msg(), now_s=10.0).vel_lateral_mps == 0.0  # old messages: static
    ev = parse_obstacle_event(_msg(vel_s_mps=-0.2, vel_lateral_mps=1), now_s=10.0)
    assert (ev.vel_s_mps, ev.vel_lateral_mps) == (-0.2, 1.0) and ev.moving_speed_mps > 1.0
    assert parse_obstacle_event(encode_obstacle_event(ev), now_s=10.0) == ev
    static = ObstacleEvent("b", 1.0, 5.0, 0.0, 1.0, 0.4, 0.4, "box")
    assert b"vel_" not in encode_obstacle_event(static)  # a static event encodes as before
    with pytest.raises(ObstacleRejected) as exc:
        parse_obstacle_event(_msg(vel_lateral_mps=30.0), now_s=10.0)
    assert exc.value.reason == "out_of_range"
    with pytest.raises(ObstacleRejected) as exc:
        parse_obstacle_event(_msg(vel_s_mps="fast"), now_s=10.0)
    assert exc.value.reason == "bad_type"
    # the constant-velocity prediction
    assert ev.predicted(12.0) == pytest.approx((30.0 - 0.4, -0.2 + 2.0))


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xff\xfe", "not_utf8"),
        (b"{not json", "not_json"),
        (b"[1, 2]", "not_object"),
        (_msg(schema_version=2), "bad_schema_version"),
        (_msg(schema_version=True), "bad_schema_version"),
        (_msg(schema_version=...), "missing_field"),
        (_msg(width_m=...), "missing_field"),
        (_msg(id=...), "missing_field"),
        (_msg(id=""), "bad_id"),
        (_msg(id=7), "bad_id"),
        (_msg(width_m="1.6"), "bad_type"),
        (_msg(height_m=True), "bad_type"),
        (_msg(width_m=-1.0), "out_of_range"),
        (_msg(width_m=0.0), "out_of_range"),
        (
            b'{"schema_version":1,"id":"a","stamp_s":10,"s_m":NaN,"lateral_m":0,'
            b'"width_m":1,"height_m":1,"length_m":1}',
            "out_of_range",
        ),
        (_msg(kind="Dragon!"), "bad_kind"),
        (_msg(kind=3), "bad_kind"),
        (_msg(stamp_s=8.0), "stale"),
        (_msg(stamp_s=12.0), "from_future"),
        (b" " * 5000, "too_large"),
    ],
)
def test_garbage_is_rejected_with_a_reason(payload, reason):
    with pytest.raises(ObstacleRejected) as exc:
        parse_obstacle_event(payload, now_s=10.0, limits=FreshnessLimits(max_age_s=0.5, max_future_s=0.5))
    assert exc.value.reason == reason
    assert reason in REASONS


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise_anything_but_rejection(data):
    try:
        parse_obstacle_event(data, now_s=0.0)
    except ObstacleRejected as exc:
        assert exc.reason in REASONS


@settings(max_examples=200, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(list(GOOD) + ["x"]),
        st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True), st.text(max_size=5)),
        max_size=10,
    )
)
def test_random_objects_are_accepted_only_when_valid(obj):
    try:
        ev = parse_obstacle_event(json.dumps(obj), now_s=0.0)
    except ObstacleRejected as exc:
        assert exc.reason in REASONS
    else:
        assert ev.width_m > 0 and ev.length_m > 0 and abs(ev.stamp_s) <= 0.5
