"""Feedback.collect in realtime: it waits for the expected streams, and with ``coalesce_s`` it reads a
burst of frames with one wake-up instead of one per frame (ServiceConfig.feedback_coalesce_s)."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from hil_gateway.service.config import ServiceConfig, ServiceConfigError, StreamTimeouts
from hil_gateway.service.feedback import Feedback
from hil_gateway.service.record import CycleState
from hil_gateway.service.scheduler import CycleTick


class TimedBuses:
    """Frames that 'arrive' at given offsets (s) after creation; counts the reads that block."""

    def __init__(self, offsets_s: list[float]) -> None:
        t0 = time.perf_counter()
        self.frames = [(t0 + dt, f"drive{i + 1}") for i, dt in enumerate(offsets_s)]
        self.blocking_reads = 0

    def recv(self, timeout_s: float | None = 0.0):
        if timeout_s and timeout_s > 0:
            self.blocking_reads += 1
            if self.frames:
                time.sleep(max(0.0, min(self.frames[0][0] - time.perf_counter(), timeout_s)))
        if self.frames and self.frames[0][0] <= time.perf_counter():
            _, stream = self.frames.pop(0)
            return "drive", SimpleNamespace(stream=stream)
        return None


class StreamFeedback(Feedback):
    """The real wait logic; a frame's decoding replaced by naming its stream."""

    def apply(self, bus_name, msg, now_s):  # noqa: ANN001, ANN201
        self.rx_this_cycle.add(msg.stream)
        return True


def _state() -> CycleState:
    return CycleState(CycleTick(0, 0.0, 0.0))


def _feedback() -> StreamFeedback:
    fb = StreamFeedback(None, None, None, [], StreamTimeouts(), ins_every_cycle=False)
    fb.expected = {f"drive{i}" for i in range(1, 5)}
    return fb


@pytest.mark.parametrize("coalesce_s", [0.0, 0.005])
def test_every_expected_stream_is_read_with_or_without_coalescing(coalesce_s):
    fb, buses, state = _feedback(), TimedBuses([0.002, 0.003, 0.004, 0.005]), _state()
    fb.collect(buses, state, 0.0, lockstep=False, wait_s=0.5, coalesce_s=coalesce_s)
    assert fb.rx_this_cycle == {"drive1", "drive2", "drive3", "drive4"}
    assert state.frames == 4
    assert not buses.frames


def test_a_burst_is_read_with_one_wake_up_when_coalescing():
    # the first frame wakes the reader; the sleep (5 ms) outlasts the rest of the burst (3 ms)
    fb, buses, state = _feedback(), TimedBuses([0.002, 0.003, 0.004, 0.005]), _state()
    fb.collect(buses, state, 0.0, lockstep=False, wait_s=0.5, coalesce_s=0.005)
    assert buses.blocking_reads == 1
    assert state.frames == 4


def test_a_stream_that_never_comes_ends_the_wait_at_its_limit():
    fb, buses, state = _feedback(), TimedBuses([0.001, 0.002, 0.003]), _state()
    t0 = time.perf_counter()
    fb.collect(buses, state, 0.0, lockstep=False, wait_s=0.05, coalesce_s=0.005)
    assert time.perf_counter() - t0 >= 0.05
    assert fb.rx_this_cycle == {"drive1", "drive2", "drive3"}


def test_the_coalescing_wait_is_checked():
    with pytest.raises(ServiceConfigError, match="feedback_coalesce_s"):
        ServiceConfig(feedback_coalesce_s=-0.001)
    with pytest.raises(ServiceConfigError, match="feedback_coalesce_s"):
        ServiceConfig(feedback_coalesce_s=0.5)
