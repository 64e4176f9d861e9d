"""Safe-stop supervisor: start-up gate, every stop cause, latching, resume only when told and clear."""

from __future__ import annotations

import math

from hil_gateway.service.supervisor import Mode, Observation, Supervisor, SupervisorConfig, active_causes

TIMEOUTS = {"ins": 0.1, "drive1": 0.05}


def _obs(t, ins=0.0, drive1=0.0, enabled=True, faulted=(), p_ok=True, p_needed=False):
    return Observation(t, {"ins": ins, "drive1": drive1}, TIMEOUTS, enabled, faulted, p_ok, p_needed)


def test_active_causes_lists_each_reason():
    assert active_causes(_obs(0.0)) == []
    obs = _obs(0.0, ins=0.2, drive1=math.inf, faulted=("drive3",), p_ok=False, p_needed=True)
    assert active_causes(obs) == ["stale:ins", "stale:drive1", "fault:drive3", "perception_lost"]
    assert active_causes(_obs(0.0, p_ok=False, p_needed=False)) == []
    assert active_causes(Observation(0.0, {}, TIMEOUTS, True)) == ["stale:ins", "stale:drive1"]


def test_refuses_to_move_until_enabled_and_fresh():
    s = Supervisor()
    assert s.update(_obs(0.0, ins=math.inf, enabled=False)) is Mode.STARTING
    assert s.update(_obs(0.02, enabled=False)) is Mode.STARTING and not s.may_move
    assert s.update(_obs(0.04, ins=math.inf)) is Mode.STARTING
    assert s.update(_obs(0.06)) is Mode.RUNNING and s.may_move
    assert s.safe_stops == 0


def test_startup_timeout_goes_to_safe_stop():
    s = Supervisor(SupervisorConfig(startup_timeout_s=1.0))
    s.update(_obs(0.0, enabled=False))
    assert s.update(_obs(1.01, enabled=False)) is Mode.SAFE_STOP
    assert s.stop_reasons == ["startup_timeout", "not_enabled"]


def _running() -> Supervisor:
    s = Supervisor(SupervisorConfig(resume_window_s=1.0))
    s.update(_obs(0.0))
    assert s.mode is Mode.RUNNING
    return s


def test_stale_stream_latches_and_needs_resume_after_recovery():
    s = _running()
    assert s.update(_obs(1.0, ins=0.15)) is Mode.SAFE_STOP
    assert s.stop_reasons == ["stale:ins"] and s.safe_stops == 1
    assert s.update(_obs(1.1)) is Mode.SAFE_STOP  # cause gone, but nobody said resume
    assert s.update(_obs(5.0)) is Mode.SAFE_STOP
    s.request_resume(5.0)
    assert s.update(_obs(5.02)) is Mode.RUNNING and s.resumes == 1


def test_resume_while_cause_active_waits_then_is_refused():
    s = _running()
    s.update(_obs(1.0, faulted=("drive2",)))
    assert s.stop_reasons == ["fault:drive2"]
    s.request_resume(1.0)
    assert s.update(_obs(1.5, faulted=("drive2",))) is Mode.SAFE_STOP and s.resume_pending
    assert s.update(_obs(2.1)) is Mode.SAFE_STOP  # cleared only after the window closed
    assert s.resumes_refused == 1 and not s.resume_pending


def test_resume_within_window_once_fault_clears():
    s = _running()
    s.update(_obs(1.0, faulted=("drive2",), enabled=False))
    s.request_resume(1.0)
    assert s.update(_obs(1.2, enabled=False)) is Mode.SAFE_STOP
    assert s.update(_obs(1.4)) is Mode.RUNNING


def test_perception_lost_stops_only_when_needed():
    s = _running()
    assert s.update(_obs(1.0, p_ok=False, p_needed=False)) is Mode.RUNNING
    assert s.update(_obs(1.02, p_ok=False, p_needed=True)) is Mode.SAFE_STOP
    assert s.stop_reasons == ["perception_lost"]


def test_operator_stop_and_resume():
    s = _running()
    s.request_stop()
    assert s.update(_obs(1.0)) is Mode.SAFE_STOP and s.stop_reasons == ["operator_stop"]
    s.request_resume(2.0)
    assert s.update(_obs(2.02)) is Mode.RUNNING
    modes = [m for _, m, _ in s.events]
    assert modes == ["running", "safe_stop", "running"]


# ---- motion supervision and resume authority -------------------------------------------------------
from hil_gateway.service.supervisor import MotionObservation  # noqa: E402


def _moving(t, **motion):
    return Observation(t, {"ins": 0.0, "drive1": 0.0}, TIMEOUTS, True, motion=MotionObservation(**motion))


def _running_under_mpc() -> Supervisor:
    s = Supervisor()
    assert s.update(_moving(0.0)) is Mode.RUNNING
    return s


def test_each_motion_cause_stops_a_running_robot():
    cases = {
        "tracking_error": {"position_error_m": 0.6},
        "lag": {"lag_m": 3.5},
        "plan": {"consecutive_fallbacks": 15},
        "estimate": {"estimate_ok": False},
    }
    for cause, motion in cases.items():
        s = _running_under_mpc()
        assert s.update(_moving(0.02, **motion)) is Mode.SAFE_STOP, cause
        assert s.stop_reasons == [cause]
    s = _running_under_mpc()
    assert s.update(_moving(0.02, yaw_error_rad=math.radians(25))) is Mode.SAFE_STOP
    s = _running_under_mpc()
    assert s.update(_moving(0.02, position_std_m=0.8)) is Mode.SAFE_STOP and s.stop_reasons == ["estimate"]


def test_figures_within_bounds_or_unknown_do_not_stop():
    s = _running_under_mpc()
    for k in range(1, 50):
        assert s.update(_moving(0.02 * k, position_error_m=0.1, lag_m=0.5, max_abs_slip=0.1)) is Mode.RUNNING
    assert s.update(_moving(1.0)) is Mode.RUNNING  # all NaN: nothing judged


def test_slip_must_be_sustained():
    s = _running_under_mpc()
    t = 0.0
    for _ in range(20):  # 0.4 s above the bound, then a good cycle: no stop
        t += 0.02
        assert s.update(_moving(t, max_abs_slip=0.9)) is Mode.RUNNING
    t += 0.02
    assert s.update(_moving(t, max_abs_slip=0.1)) is Mode.RUNNING
    modes = []
    for _ in range(30):
        t += 0.02
        modes.append(s.update(_moving(t, max_abs_slip=0.9)))
    assert modes[-1] is Mode.SAFE_STOP and s.stop_reasons == ["slip"]
    assert modes.index(Mode.SAFE_STOP) >= 24  # 0.5 s of sustained slip, not earlier


def test_resume_sent_while_running_is_refused_and_cannot_clear_a_later_stop():
    s = _running_under_mpc()
    assert s.request_resume(0.5) is False and s.resumes_refused == 1
    assert s.update(_moving(0.6, position_error_m=1.0)) is Mode.SAFE_STOP
    for k in range(1, 100):  # causes gone, the old resume would still be "in its window"
        assert s.update(_moving(0.6 + 0.02 * k)) is Mode.SAFE_STOP
    assert s.request_resume(3.0) is True
    assert s.update(_moving(3.02)) is Mode.RUNNING and s.resumes == 1


def test_a_resume_before_the_stop_is_refused():
    s = _running_under_mpc()
    s.update(_moving(1.0, lag_m=10.0))
    assert s.mode is Mode.SAFE_STOP and s.stopped_at_s == 1.0
    assert s.request_resume(0.9) is False  # stamped before the stop
    assert s.update(_moving(1.02)) is Mode.SAFE_STOP


def test_events_are_a_bounded_ring():
    s = Supervisor(SupervisorConfig(events_kept=10))
    for k in range(100):
        s.request_resume(float(k))  # refused: each one is an event
    assert len(s.events) == 10 and s.events[-1][0] == 99.0
