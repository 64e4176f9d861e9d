"""The CAN monitor on its own: the duplicate-producer rule against late answers, event causes, bounds."""

from __future__ import annotations

import pytest

from hil_gateway.service.can_monitor import MAX_KEYS, CanMonitor, CanMonitorConfig

PERIOD = 0.02


def _periods(mon: CanMonitor, answers: list[int], t0: float = 0.0) -> list[list[str]]:
    """One period per entry: SYNC, then that many drive1 TPDO1 frames; the causes after each."""
    out = []
    for k, n in enumerate(answers):
        t = t0 + k * PERIOD
        mon.start_period(t)
        for _ in range(n):
            mon.on_frame("drive_status", "drive1", {"statusword": 0x27}, t)
        out.append(mon.causes(t))
    return out


def test_late_answers_bunched_with_the_next_are_no_second_producer():
    mon = CanMonitor()
    # realtime under load: every 4th answer misses its period and arrives with the next one
    answers = [1, 1, 0, 2] * 50
    assert all(c == [] for c in _periods(mon, answers))
    assert mon.duplicates["drive1.status"] == 50  # counted: two frames in one period, 50 times


def test_a_stalled_producer_catching_up_is_no_second_producer():
    """Measured in User-Mode Linux: the plant process stalled for a few periods, then every late answer
    came in one period; a window rule that gave no credit for SYNCs before its oldest frame stopped the
    robot a window later. Owed SYNCs are paid by the late answers, up to duplicate_credit_max."""
    cfg = CanMonitorConfig(duplicate_limit=3)
    for stall in range(1, cfg.duplicate_credit_max + 1):
        mon = CanMonitor(cfg)
        answers = [1] * 20 + [0] * stall + [stall + 1] + [1] * 80
        assert all(c == [] for c in _periods(mon, answers)), stall


def test_a_second_producer_answering_every_sync_is_a_cause_after_the_limit():
    mon = CanMonitor(CanMonitorConfig(duplicate_limit=3))
    causes = _periods(mon, [1] * 20 + [2] * 5)
    assert causes[21] == [] and causes[22] == ["can:duplicate_producer:drive1.status"]
    gone = _periods(mon, [1] * 60, t0=25 * PERIOD)  # the spoofer stops: the cause leaves with the window
    assert gone[0] == ["can:duplicate_producer:drive1.status"] and gone[-1] == []


def test_a_silent_stream_earns_no_credit_against_a_later_spoofer():
    mon = CanMonitor(CanMonitorConfig(duplicate_limit=3))
    # silent (e.g. not yet operational), then two per SYNC: the silence earned duplicate_credit_max (10)
    # SYNCs, spent after 9 periods; from then one extra a period, the limit (3) reached in the 12th
    causes = _periods(mon, [0] * 30 + [2] * 12)
    assert causes[-2] == [] and causes[-1] == ["can:duplicate_producer:drive1.status"]


def test_event_kinds_react_as_configured_and_counts_are_bounded():
    mon = CanMonitor(CanMonitorConfig(foreign_nmt="count", emcy="safe_stop"))
    mon.start_period(0.0)
    mon.on_frame("nmt", "gateway", {"command": 2, "target_node": 3}, 0.0)
    mon.on_frame("sync", "gateway", {}, 0.0)
    mon.on_frame("emcy", "drive2", {"error_code": 0x2310}, 0.0)
    mon.on_frame("emcy", "drive2", {"error_code": 0x0000}, 0.0)
    assert mon.causes(0.0) == ["can:emcy:drive2", "can:foreign_master:sync"]
    mon.start_period(PERIOD)
    assert mon.causes(PERIOD) == []  # events are causes in the period that saw them
    for code in range(3 * MAX_KEYS):
        mon.on_frame("emcy", "drive3", {"error_code": code + 1}, PERIOD)
    assert len(mon.emcy_counts) <= MAX_KEYS + 1 and mon.emcy_counts[("drive3", -1)] > 0
    s = mon.summary()
    assert s["foreign_nmt"] == 1 and s["foreign_master"] == {"sync": 1}
    assert s["emcy"]["resets"] == 1 and s["emcy"]["frames"] == 1 + 3 * MAX_KEYS
    assert len(s["emcy"]["latest"]) == 8 and s["reactions"]["foreign_nmt"] == "count"


@pytest.mark.parametrize(
    "kw",
    [
        {"emcy": "ignore"},
        {"duplicate_limit": 0},
        {"duplicate_window_s": 0.0},
        {"duplicate_window_s": 60},
        {"duplicate_credit_max": 0},
    ],
)
def test_bad_monitor_settings_are_refused(kw):
    with pytest.raises(ValueError):
        CanMonitorConfig(**kw)
