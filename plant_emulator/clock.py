"""Plant clocks: how the emulator's plant time relates to the wall clock and to the SYNC frames.

- ``realtime``: plant time is wall time since start (``time.monotonic``); the physics is advanced to "now"
  whenever the emulator looks at the bus. As on a bench.
- ``lockstep``: plant time moves only when a SYNC arrives, by exactly one control period; nothing else
  (wall time, frame timing) affects the run, so it is deterministic and runs as fast as the CPU allows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal, Protocol

ClockMode = Literal["realtime", "lockstep"]
CLOCK_MODES: tuple[str, ...] = ("realtime", "lockstep")


class PlantClock(Protocol):
    """What the emulator asks its clock."""

    mode: ClockMode

    def target_time_s(self) -> float:
        """Plant time the physics should have reached now, s."""
        ...

    def on_sync(self) -> None:
        """A SYNC frame arrived."""
        ...


UNIX_OFFSET_REFRESH_S = 1.0
"""``RealtimeClock.unix_offset_s`` reads the Unix clock again after this much plant time, s."""


@dataclass
class RealtimeClock:
    """Plant time = wall time since construction (monotonic clock), s."""

    mode: ClockMode = "realtime"
    _t0: float = field(default_factory=time.monotonic)
    _unix_offset: tuple[float, float] | None = None  # (Unix time at plant time 0, plant time it was read)

    def target_time_s(self) -> float:
        """Seconds since the clock started."""
        return time.monotonic() - self._t0

    def unix_offset_s(self, plant_t_s: float) -> float:
        """Unix time at plant time 0, s (a plant time + this = its Unix time). Read from the clocks at
        most once per ``UNIX_OFFSET_REFRESH_S`` of plant time (``plant_t_s``: the plant's time now), as a
        clock read is a system call in User-Mode Linux; a skip moves it at once, and a step of the Unix
        clock is followed within the refresh time."""
        cached = self._unix_offset
        if cached is None or not 0.0 <= plant_t_s - cached[1] < UNIX_OFFSET_REFRESH_S:
            cached = self._unix_offset = (time.time() - self.target_time_s(), plant_t_s)
        return cached[0]

    def on_sync(self) -> None:
        """SYNCs do not move a real-time clock."""

    def restart(self) -> None:
        """Plant time 0 is now."""
        self._t0 = time.monotonic()
        self._unix_offset = None

    def skip(self, seconds: float) -> None:
        """Wall time the plant did not simulate: plant time falls behind the wall clock by ``seconds``."""
        self._t0 += seconds
        if self._unix_offset is not None:
            self._unix_offset = (self._unix_offset[0] + seconds, self._unix_offset[1])


@dataclass
class LockstepClock:
    """Plant time = number of SYNCs received x control period, s."""

    period_s: float = 0.02
    mode: ClockMode = "lockstep"
    syncs: int = 0

    def __post_init__(self) -> None:
        if not self.period_s > 0:
            raise ValueError(f"control period must be > 0 s, got {self.period_s}")

    def target_time_s(self) -> float:
        """syncs x period_s."""
        return self.syncs * self.period_s

    def on_sync(self) -> None:
        """Advance by one control period."""
        self.syncs += 1


def make_clock(mode: str, period_s: float) -> RealtimeClock | LockstepClock:
    """Clock for ``mode`` ("realtime" | "lockstep"); ValueError for anything else."""
    if mode == "realtime":
        return RealtimeClock()
    if mode == "lockstep":
        return LockstepClock(period_s=period_s)
    raise ValueError(f"unknown clock {mode!r}; choose one of {CLOCK_MODES}")
