"""Obstacle table and inbox: newest event per id, hold time, counters, perception health."""

from __future__ import annotations

import threading

from hil_gateway.perception.obstacles import Inbox, ObstacleTable, PerceptionConfig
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
