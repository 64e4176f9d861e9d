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


@dataclass
class RealtimeClock:
    """Plant time = wall time since construction (monotonic clock), s."""

    mode: ClockMode = "realtime"
    _t0: float = field(default_factory=time.monotonic)

    def target_time_s(self) -> float:
        """Seconds since the clock started."""
        return time.monotonic() - self._t0

    def on_sync(self) -> None:
        """SYNCs do not move a real-time clock."""

    def restart(self) -> None:
        """Plant time 0 is now."""
        self._t0 = time.monotonic()

    def skip(self, seconds: float) -> None:
        """Wall time the plant did not simulate: plant time falls behind the wall clock by ``seconds``."""
        self._t0 += seconds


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
