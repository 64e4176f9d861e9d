"""GNSS seconds-of-week (INSPVACMP ``MessageTime``) -> the service clock, for ``InsSample.measured_t_s``.

A solution measured at GNSS time g arrives at service time a = g + c + L, with c the (unknown, slowly
drifting) offset between the two clocks and L >= L_min the delivery latency (the receiver's computation,
its output queue, the CAN frame and our read; L_min is the SPAN's output latency, 20 ms on the SPAN-CPT
datasheet figures quoted in issue 9). The jitter L - L_min is never negative, so the minimum of
a - g over a sliding window is c + L_min, robust to any late frame; the measurement time on the service
clock is then

    t_meas = g + min_window(a - g) - L_min.

L_min itself is not observable from arrival times: it is configured (``latency_floor_s``). With a host
clock disciplined to GNSS time (PPS) c is known instead and the window only filters that.

Seconds of week restart at 0 every 604800 s (GPS week rollover); the clock unwraps them into a continuous
GNSS time (a drop by more than half a week is the next week; a late sample from before a rollover is
placed in the previous week).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

SECONDS_PER_WEEK = 604800.0


@dataclass
class GnssClock:
    """Maps GNSS seconds of week to the service clock (see the module docstring).

    Args:
        window: number of recent samples the offset minimum is taken over (250 = 5 s at 50 Hz; long
            enough to contain an undelayed frame, short enough to follow clock drift and steps).
        latency_floor_s: L_min, the least delivery latency of a solution, s (subtracted from the offset).

    ``counters`` counts rejected input per reason (``invalid``) and ``week_rollover``.
    """

    window: int = 250
    latency_floor_s: float = 0.0
    counters: dict[str, int] = field(default_factory=dict)
    _mins: deque = field(default_factory=deque)  # (sample index, offset), offsets increasing
    _n: int = 0
    _week: int = 0
    _last_sow_s: float | None = None

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError(f"GnssClock.window must be >= 1, got {self.window}")
        if not (math.isfinite(self.latency_floor_s) and self.latency_floor_s >= 0.0):
            raise ValueError(f"GnssClock.latency_floor_s must be >= 0, got {self.latency_floor_s}")

    def _count(self, reason: str) -> None:
        self.counters[reason] = self.counters.get(reason, 0) + 1

    @staticmethod
    def _valid_sow(sow_s: float) -> bool:
        return math.isfinite(sow_s) and 0.0 <= sow_s < SECONDS_PER_WEEK + 1.0  # a leap second may reach it

    def gnss_time_s(self, sow_s: float) -> float:
        """Continuous GNSS time, s since the start of the first week seen, of seconds of week ``sow_s``.

        Does not advance the week counter (``update`` does).
        """
        return self._unwrap(sow_s)[0]

    def _unwrap(self, sow_s: float) -> tuple[float, bool]:
        """(continuous GNSS time, is it a new week) of ``sow_s`` relative to the latest sample."""
        last = self._last_sow_s
        if last is None:
            return sow_s, False
        if last - sow_s > 0.5 * SECONDS_PER_WEEK:
            return (self._week + 1) * SECONDS_PER_WEEK + sow_s, True
        if sow_s - last > 0.5 * SECONDS_PER_WEEK:  # late sample from before the last rollover
            return (self._week - 1) * SECONDS_PER_WEEK + sow_s, False
        return self._week * SECONDS_PER_WEEK + sow_s, False

    def update(self, gnss_sow_s: float, arrival_s: float) -> float | None:
        """Take one solution (GNSS seconds of week, service arrival time, s); its measurement time, s.

        None (counted as ``invalid``) for a non-finite or out-of-range input: the caller then leaves
        ``measured_t_s`` unset.
        """
        if not (self._valid_sow(gnss_sow_s) and math.isfinite(arrival_s)):
            self._count("invalid")
            return None
        g, new_week = self._unwrap(gnss_sow_s)
        if new_week:
            self._week += 1
            self._last_sow_s = gnss_sow_s
            self._count("week_rollover")
        elif self._last_sow_s is None or self._week * SECONDS_PER_WEEK + self._last_sow_s < g:
            self._last_sow_s = gnss_sow_s
        off = arrival_s - g
        mins = self._mins
        while mins and mins[-1][1] >= off:
            mins.pop()
        mins.append((self._n, off))
        while mins[0][0] <= self._n - self.window:
            mins.popleft()
        self._n += 1
        return g + mins[0][1] - self.latency_floor_s

    @property
    def offset_s(self) -> float | None:
        """Current estimate of c + L_min (service minus GNSS time of an undelayed sample), s."""
        return self._mins[0][1] if self._mins else None

    def to_service_s(self, gnss_sow_s: float) -> float | None:
        """Service-clock time of GNSS seconds of week ``gnss_sow_s`` with the current offset (None before
        the first sample or for an invalid input)."""
        if not self._mins or not self._valid_sow(gnss_sow_s):
            return None
        return self.gnss_time_s(gnss_sow_s) + self._mins[0][1] - self.latency_floor_s
