"""Absolute-deadline scheduler on a fake monotonic clock: no drift, misses counted, periods skipped."""

from __future__ import annotations

from hil_gateway.service.scheduler import LockstepScheduler, RealtimeScheduler


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        assert dt > 0
        self.t += dt + 0.0001  # the OS wakes us a little late


def test_deadlines_are_absolute_and_do_not_drift():
    c = FakeClock()
    s = RealtimeScheduler(period_s=0.02, clock=c, sleep=c.sleep)
    for _ in range(1000):
        tick = s.wait_next()
        c.t += 0.005  # work
    assert tick.index == 999
    assert abs(tick.t_s - 999 * 0.02) < 1e-9
    assert abs(c.t - (100.0 + 999 * 0.02 + 0.0051)) < 1e-6  # no accumulated oversleep
    assert s.deadline_misses == 0 and s.skipped_periods == 0
    st = s.stats.summary()
    assert abs(st["late_ms_p50"] - 0.1) < 1e-6 and abs(st["busy_ms_max"] - 5.0) < 1e-6


def test_overrun_counts_a_miss_and_skips_lost_periods():
    c = FakeClock()
    s = RealtimeScheduler(period_s=0.02, clock=c, sleep=c.sleep)
    s.wait_next()
    c.t += 0.015
    s.wait_next()  # on time
    c.t += 0.03  # overran into the next period by 10 ms (half a period): a miss, no skip
    t2 = s.wait_next()
    assert t2.index == 2 and s.deadline_misses == 1 and s.skipped_periods == 0
    c.t += 0.075  # lost more than 3 whole periods
    t3 = s.wait_next()
    assert s.skipped_periods >= 2 and s.deadline_misses == 2
    assert t3.t_s > c.t - 100.0 - 0.02


def test_lockstep_clock_is_index_times_period():
    s = LockstepScheduler(period_s=0.02)
    ticks = [s.wait_next() for _ in range(5)]
    assert [t.index for t in ticks] == [0, 1, 2, 3, 4]
    assert abs(ticks[-1].t_s - 0.08) < 1e-12 and s.deadline_misses == 0


def test_jitter_stats_keep_a_bounded_ring_and_the_overall_max():
    from hil_gateway.service.scheduler import JITTER_KEPT, JitterStats

    st = JitterStats()
    for k in range(JITTER_KEPT + 5000):
        st.add_late(1e-3 if k != 10 else 0.5)  # the largest lateness is long out of the ring
    assert len(st.late_s) == JITTER_KEPT
    s = st.summary()
    assert s["late_ms_max"] == 500.0 and s["late_ms_p50"] == 1.0


def test_jitter_stats_give_the_mean_busy_time():
    from hil_gateway.service.scheduler import JitterStats

    st = JitterStats()
    for busy in (1e-3, 2e-3, 6e-3):
        st.add_busy(busy)
    s = st.summary()
    assert abs(s["busy_ms_mean"] - 3.0) < 1e-12 and s["busy_ms_p50"] == 2.0 and s["busy_ms_max"] == 6.0
