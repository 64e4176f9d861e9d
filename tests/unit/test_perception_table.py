"""Obstacle table and inbox: newest event per id, hold time, counters, perception health."""

from __future__ import annotations

import threading

from hil_gateway.perception.obstacles import MAX_SOURCES, FairInbox, Inbox, ObstacleTable, PerceptionConfig
from hil_gateway.perception.schema import encode_obstacle_event
from hil_gateway.world.obstacles import ObstacleEvent


def _ev(ident: str, stamp: float, s: float = 30.0) -> bytes:
    return encode_obstacle_event(ObstacleEvent(ident, stamp, s, 0.0, 1.6, 0.4, 0.4, "box"))


def test_newest_event_per_id_is_kept_and_sorted_by_s():
    t = ObstacleTable(PerceptionConfig(max_age_s=0.5, hold_s=1.0))
    t.ingest([_ev("b", 1.0, s=50.0), _ev("a", 1.0, s=30.0), _ev("a", 1.1, s=29.0), _ev("a", 0.9, s=1.0)], 1.2)
    vis = t.visible(1.2)
    assert [e.id for e in vis] == ["a", "b"]
    assert vis[0].s_m == 29.0 and t.accepted == 4


def test_obstacles_expire_after_hold_time():
    t = ObstacleTable(PerceptionConfig(hold_s=1.0))
    t.ingest([_ev("a", 1.0)], 1.0)
    assert len(t.visible(1.9)) == 1
    assert t.visible(2.01) == []


def test_stale_and_garbage_counted_and_ignored():
    t = ObstacleTable(PerceptionConfig(max_age_s=0.5))
    errs = t.ingest([_ev("a", 1.0), b"garbage", b"{}"], 2.0)
    assert [e.reason for e in errs] == ["stale", "not_json", "missing_field"]
    assert t.rejected == {"stale": 1, "not_json": 1, "missing_field": 1}
    assert t.visible(2.0) == []


def test_perception_health_follows_tokens_and_garbage_runs():
    t = ObstacleTable(PerceptionConfig(max_consecutive_rejects=3))
    assert not t.perception_ok
    t.liveliness("bitnaza/perception/alive/a", True)
    assert t.perception_ok
    t.ingest([b"x", b"y"], 0.0)
    assert t.perception_ok
    t.ingest([b"z"], 0.0)
    assert not t.perception_ok and t.perception_alive
    t.ingest([_ev("a", 0.0)], 0.0)
    assert t.perception_ok
    t.liveliness("bitnaza/perception/alive/a", False)
    assert not t.perception_alive and not t.perception_ok


def test_inbox_is_thread_safe_and_drops_when_full():
    box: Inbox[int] = Inbox(maxsize=1000)
    threads = [threading.Thread(target=lambda: [box.put(i) for i in range(300)]) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    items = box.drain()
    assert len(items) == 1000 and box.dropped == 200
    assert box.drain() == []


def test_a_flooding_source_loses_only_its_own_messages():
    box: FairInbox[bytes] = FairInbox(per_source=50)
    for i in range(10_000):
        box.put(b"flood %d" % i, "attacker")
        if i % 1000 == 0:
            box.put(b"real %d" % i, "perception")
    got = box.drain(limit=20)
    assert sum(p.startswith(b"real") for p in got) == 10  # in turn: every real message in the first 20
    assert box.rejected["full"] == 10_000 - 50 and box.dropped_by_source == {"attacker": 10_000 - 50}
    rest = box.drain()
    assert len(rest) == 40 and box.drain() == []


def test_fair_inbox_bounds_the_number_of_sources():
    box: FairInbox[int] = FairInbox(per_source=4)
    for src in range(100):
        for k in range(4):
            box.put(k, f"s{src}")
    items = box.drain()
    assert len(items) == (MAX_SOURCES + 1) * 4  # the sources beyond MAX_SOURCES share one queue "other"
    assert box.rejected["full"] == 100 * 4 - len(items)


def test_events_of_one_id_are_rate_limited_without_starving_other_ids():
    t = ObstacleTable(PerceptionConfig(max_events_per_id_per_s=20.0, max_age_s=10.0, hold_s=10.0))
    flood = [_ev("spam", 0.0 + k * 1e-4, s=10.0) for k in range(1000)]
    t.ingest(flood + [_ev("real", 0.0, s=40.0)], 0.1)
    assert t.rate_limited == 1000 - 20 and t.accepted == 21  # one second's worth passes, then the rate
    assert [e.id for e in t.visible(0.1)] == ["spam", "real"]
    t.ingest([_ev("spam", 0.5, s=10.0) for _ in range(30)], 0.6)
    assert t.accepted == 21 + 10  # 0.5 s at 20 per second refilled 10
    assert t.consecutive_rejects == 0  # rate limiting is not garbage


def test_more_obstacle_ids_than_the_table_holds_is_a_perception_fault():
    t = ObstacleTable(PerceptionConfig(max_obstacles=8, max_consecutive_rejects=5))
    t.liveliness("bitnaza/perception/alive/a", True)
    errs = t.ingest([_ev(f"id{k}", 1.0) for k in range(20)], 1.0)
    assert len(t.visible(1.0)) == 8 and [e.reason for e in errs] == ["table_full"] * 12
    assert not t.perception_ok  # a run of table_full marks perception as faulty
    assert len(t.visible(2.5)) == 0  # held events expire: room again
    t.ingest([_ev("new", 2.5)], 2.5)
    assert [e.id for e in t.visible(2.5)] == ["new"] and t.perception_ok


def test_liveliness_tokens_are_bounded():
    t = ObstacleTable()
    for k in range(1000):
        t.liveliness(f"bitnaza/perception/alive/n{k}", True)
    assert t.tokens_ignored == 1000 - 64 and t.perception_alive
