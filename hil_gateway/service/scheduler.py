"""Cycle scheduling: absolute deadlines on a monotonic clock (realtime) or a lockstep clock (demo, tests).

Realtime: cycle k starts at t0 + k * period_s (absolute, so errors do not accumulate). A cycle that
starts later than ``miss_threshold_s`` after its deadline is a deadline miss; when a whole period or
more was lost, the missed periods are skipped (counted) instead of being run back to back.
Lockstep: the clock is the cycle index times the period; nothing sleeps.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CycleTick:
    """One cycle as the scheduler started it.

    Attributes:
        index: cycle number k (skipped periods included).
        t_s: the cycle's clock value, s: deadline (realtime, monotonic time since start) or k * period.
        late_s: how late the cycle started after its deadline, s (0 in lockstep).
        deadline_misses: deadline misses the scheduler has counted so far, this cycle included.
    """

    index: int
    t_s: float
    late_s: float
    deadline_misses: int = 0


JITTER_KEPT = 1 << 16  # cycles whose lateness and busy time are kept (about 22 min at 50 Hz)


class _Ring:
    """The newest ``size`` values in a preallocated array (no allocation per value: a service running
    for days neither grows nor churns memory), and the largest value ever added."""

    def __init__(self, size: int = JITTER_KEPT) -> None:
        self._a = np.zeros(size)
        self._n = 0
        self.max = 0.0

    def append(self, value: float) -> None:
        self._a[self._n % len(self._a)] = value
        self._n += 1
        if value > self.max:
            self.max = value

    def values(self) -> np.ndarray:
        """The kept values (oldest first is not guaranteed; only statistics are taken)."""
        return self._a[: min(self._n, len(self._a))]

    def __len__(self) -> int:
        return min(self._n, len(self._a))


@dataclass
class JitterStats:
    """Start-time lateness and busy time of the newest JITTER_KEPT cycles (a preallocated ring), s, and the
    largest of every cycle since the start (a service that runs for days keeps a bounded record)."""

    late_s: _Ring = field(default_factory=_Ring)
    busy_s: _Ring = field(default_factory=_Ring)

    def add_late(self, late_s: float) -> None:
        self.late_s.append(late_s)

    def add_busy(self, busy_s: float) -> None:
        self.busy_s.append(busy_s)

    def summary(self) -> dict[str, float]:
        """p50/p99 (newest JITTER_KEPT cycles) and max (every cycle) of lateness and busy time, in ms, and
        the mean busy time (newest JITTER_KEPT cycles): a cycle's wall time from its start to the next wait,
        which is its compute time where nothing preempts it (a SCHED_FIFO control thread)."""
        out: dict[str, float] = {}
        for name, ring in (("late", self.late_s), ("busy", self.busy_s)):
            if not len(ring):
                continue
            a = ring.values() * 1e3
            out[f"{name}_ms_p50"] = float(np.percentile(a, 50))
            out[f"{name}_ms_p99"] = float(np.percentile(a, 99))
            out[f"{name}_ms_max"] = float(ring.max * 1e3)
            if name == "busy":
                out["busy_ms_mean"] = float(np.mean(a))
        return out


@dataclass
class RealtimeScheduler:
    """Absolute-deadline scheduler on ``time.monotonic``.

    Attributes:
        period_s: control period, s (default 0.02, see docs/architecture.md "Clocks and rates").
        miss_threshold_s: lateness above this counts as a deadline miss, s (default: half a period).
    """

    period_s: float = 0.02
    miss_threshold_s: float | None = None
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    deadline_misses: int = 0
    skipped_periods: int = 0
    stats: JitterStats = field(default_factory=JitterStats)
    _t0: float | None = None
    _k: int = 0
    _cycle_start: float | None = None

    def __post_init__(self) -> None:
        if not self.period_s > 0:
            raise ValueError("period_s must be > 0")
        if self.miss_threshold_s is None:
            self.miss_threshold_s = 0.5 * self.period_s

    def wait_next(self) -> CycleTick:
        """Sleep until the next cycle's deadline and return it (the first call starts the clock)."""
        now = self.clock()
        if self._cycle_start is not None:
            self.stats.add_busy(now - self._cycle_start)
        if self._t0 is None:
            self._t0 = now
            self._k = 0
        else:
            self._k += 1
            deadline = self._t0 + self._k * self.period_s
            if now - deadline >= self.period_s:  # whole periods lost: skip them
                lost = int((now - deadline) // self.period_s)
                self._k += lost
                self.skipped_periods += lost
                self.deadline_misses += 1
            deadline = self._t0 + self._k * self.period_s
            if deadline > now:
                self.sleep(deadline - now)
                now = self.clock()
        deadline = self._t0 + self._k * self.period_s
        late = max(0.0, now - deadline)
        if late > self.miss_threshold_s:
            self.deadline_misses += 1
        self.stats.add_late(late)
        self._cycle_start = now
        return CycleTick(self._k, deadline - self._t0, late, self.deadline_misses)


@dataclass
class LockstepScheduler:
    """Lockstep clock: cycle k has t_s = k * period_s, no sleeping, no misses."""

    period_s: float = 0.02
    deadline_misses: int = 0
    skipped_periods: int = 0
    stats: JitterStats = field(default_factory=JitterStats)
    clock: Callable[[], float] = time.perf_counter
    _k: int = -1
    _cycle_start: float | None = None

    def wait_next(self) -> CycleTick:
        now = self.clock()
        if self._cycle_start is not None:
            self.stats.add_busy(now - self._cycle_start)
        self._cycle_start = now
        self._k += 1
        return CycleTick(self._k, self._k * self.period_s, 0.0)
