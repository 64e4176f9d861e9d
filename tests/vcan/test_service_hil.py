"""Closed-loop HIL over real SocketCAN (vcan0): the gateway in this process, the plant emulator and the
perception stand-in in a separate process (``hil-gateway demo --bus socketcan --channel vcan0``), lockstep
unless a test says realtime.

CI cost (one UML CPU): Test 1 full (26 s of plant time), Test 4 full (46 s), the fault tests 5-10 s each,
the zenoh client test 10 s, Test 4 in realtime (46 s of wall time). The 134 m route (155 s of plant time,
about 8 min of wall time embedded on this machine, more in UML) is also marked ``slow``.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from hil_gateway.hil.demo import DemoOptions, run_demo
from hil_gateway.hil.sim import run_closed_loop
from hil_gateway.model.params import load_robot_params
from hil_gateway.rt import HARNESS_FIFO_PRIORITY
from hil_gateway.world.scenario import load_scenario

pytestmark = pytest.mark.vcan

# Test 1 over CAN vs the pure simulation: the max |error| may differ by at most this much
TOL_POS_M = 0.005  # measured here: |difference| <= 0.0003 m (embedded), INS quantization is far below
TOL_YAW_DEG = 0.15  # measured: 0.006 deg; INSPVACMP azimuth resolution 0.01 deg


def _demo(tmp_path, vcan0, scenario, **kw):
    kw.setdefault("plant", "ideal")  # these tests compare with the model's own numbers
    return run_demo(DemoOptions(scenario=scenario, out=tmp_path, bus="socketcan", channel=vcan0, **kw))


def test_test1_over_can_matches_the_pure_simulation(tmp_path, vcan0):
    sim = run_closed_loop(load_scenario("test1"), load_robot_params(), plant="ideal").metrics
    res = _demo(tmp_path, vcan0, "test1")
    m = res.metrics
    assert m["completed"] and sim["completed"]
    assert m["safe_stops"] == 0 and m["frame_errors"] == 0 and m["collisions"] == 0
    for key, tol in (
        ("max_abs_error_x_m", TOL_POS_M),
        ("max_abs_error_y_m", TOL_POS_M),
        ("max_abs_error_yaw_deg", TOL_YAW_DEG),
    ):
        assert abs(m[key] - sim[key]) <= tol, (key, m[key], sim[key])
    assert (tmp_path / "metrics.json").exists() and (tmp_path / "can_trace.log").stat().st_size > 0


def test_test4_crosses_both_obstacles_widening_with_gamma_1(tmp_path, vcan0):
    res = _demo(tmp_path, vcan0, "test4")
    m = res.metrics
    assert m["completed"], m
    assert m["collisions"] == 0 and m["safe_stops"] == 0
    a = res.log.arrays()
    # the track ramps out ("widen") and back ("restore") run the time-varying model: Gamma = 1 (eq 9)
    widen = np.array([b in ("widen", "restore") for b in a["behaviour"]])
    raise_ = np.array([b in ("raise", "raised", "lower") for b in a["behaviour"]])
    assert widen.any() and raise_.any()
    assert np.all(a["gamma"][widen] == 1)
    assert np.all(a["gamma"][raise_] == 0)  # the tall narrow post is crossed with Gamma = 0
    decisions = {pid: p.decision for pid, p in res.gateway.controller.planner.plans.items()}
    assert decisions == {"box1": "widen", "post2": "raise"}
    assert m["obstacle_events_accepted"] > 0


@pytest.mark.slow  # about 15 min in UML on one CPU: deselect with -m "vcan and not slow" for a fast CI
def test_route_completes(tmp_path, vcan0):
    res = _demo(tmp_path, vcan0, "route")
    m = res.metrics
    assert m["completed"] and m["collisions"] == 0 and m["safe_stops"] == 0, m
    assert m["max_abs_slip"] < 0.05  # measured 0.012 (embedded run); Burckhardt peak slip is about 0.17
    decisions = {p.decision for p in res.gateway.controller.planner.plans.values()}
    assert {"widen", "raise"} <= decisions


# ---- faults ------------------------------------------------------------------------------------------
SAFE_STOP_WITHIN_S = 0.2  # stream timeout (0.1 s) + two control periods
# the plant's clock runs one period ahead of the gateway's (the plant advances on the SYNC of a cycle)
CLOCK_SKEW_S = 0.021
STOPPED_WITHIN_S = 3.0  # robot slower than 0.05 m/s within this after the fault


def _stop_time(res) -> float:
    ev = [t for t, mode, _ in res.gateway.supervisor.events if mode == "safe_stop"]
    assert ev, res.gateway.supervisor.events
    return ev[0]


def _check_stopped(res, fault_t):
    stopped = res.plant.stopped_after_fault_s
    assert stopped and stopped[0] is not None, res.plant.speed_log[-20:]
    assert stopped[0] - fault_t <= STOPPED_WITHIN_S
    speeds = [v for t, v in res.plant.speed_log if t > stopped[0] + 0.5]
    assert speeds and max(speeds) < 0.1  # and it stays stopped (no resume was sent)


@pytest.mark.parametrize(
    ("kind", "arg", "reasons"),
    [
        ("ins_stop", 0, {"stale:ins"}),
        ("drive_silent", 2, {"stale:drive2.status", "stale:drive2.motion"}),
        ("drive_fault", 3, {"fault:drive3"}),
    ],
)
def test_feedback_faults_stop_the_robot(tmp_path, vcan0, kind, arg, reasons):
    from hil_gateway.hil.plant_side import Fault

    fault_t = 3.0
    res = _demo(
        tmp_path,
        vcan0,
        "test1",
        duration_s=7.0,
        run_limit_s=7.0,
        faults=[Fault(fault_t, kind, arg)],
        plots=False,
    )
    t_stop = _stop_time(res)
    assert -CLOCK_SKEW_S <= t_stop - fault_t <= SAFE_STOP_WITHIN_S
    assert reasons <= set(res.gateway.supervisor.stop_reasons)
    _check_stopped(res, fault_t)
    assert res.gateway.supervisor.mode.value in ("safe_stop", "shutdown")
    assert res.gateway.supervisor.resumes == 0


def test_bad_crc_frame_is_counted_and_ignored(tmp_path, vcan0):
    from hil_gateway.hil.plant_side import Fault

    res = _demo(tmp_path, vcan0, "test1", duration_s=5.0, faults=[Fault(2.0, "bad_crc")], plots=False)
    assert res.metrics["frame_errors_by_reason"].get("bad_crc") == 1
    assert res.metrics["safe_stops"] == 0  # one corrupted frame is dropped, not a reason to stop


@pytest.mark.parametrize("kind", ["perception_garbage", "perception_gone"])
def test_perception_lost_while_widening_stops_the_robot(tmp_path, vcan0, kind):
    from hil_gateway.hil.plant_side import Fault

    # test4 starts widening for box1 (s = 12 m) at about 6.4 s: fault well inside the widening
    fault_t = 7.0
    res = _demo(
        tmp_path,
        vcan0,
        "test4",
        duration_s=fault_t + 3.0,
        run_limit_s=fault_t + 3.0,
        faults=[Fault(fault_t, kind)],
        plots=False,
    )
    a = res.log.arrays()
    assert "widen" in a["behaviour"]  # the behaviour that depends on perception was active
    assert "perception_lost" in res.gateway.supervisor.stop_reasons, res.gateway.supervisor.events
    t_stop = _stop_time(res)
    limit = 0.3 if kind == "perception_gone" else 0.3 + 10 * 0.1  # 10 bad messages at 10 Hz
    assert t_stop - fault_t <= limit
    _check_stopped(res, fault_t)
    if kind == "perception_garbage":
        assert sum(res.metrics["obstacle_events_rejected"].values()) >= 10


def test_resume_after_the_cause_is_gone(tmp_path, vcan0):
    from hil_gateway.hil.plant_side import Fault

    res = _demo(
        tmp_path,
        vcan0,
        "test1",
        duration_s=6.0,
        run_limit_s=8.0,
        faults=[Fault(2.0, "ins_stop"), Fault(3.0, "restore")],
        resume_at_s=[4.0],
        plots=False,
    )
    modes = [mode for _, mode, _ in res.gateway.supervisor.events]
    assert modes[:3] == ["running", "safe_stop", "running"], res.gateway.supervisor.events
    t_resume = [t for t, mode, why in res.gateway.supervisor.events if why == "resumed"][0]
    assert 4.0 <= t_resume <= 4.1  # only once told, although the INS was back at 3 s


# ---- a user's perception node ------------------------------------------------------------------------
CLIENT = r"""
import json, sys, time, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("listen/endpoints", "[]")
conf.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
s = zenoh.open(conf)
token = s.liveliness().declare_token("bitnaza/perception/alive/user-node")
status = {}
def on_status(smp):
    status.update(json.loads(smp.payload.to_bytes()))
sub = s.declare_subscriber("bitnaza/gateway/status", on_status)
end = time.time() + 120
while time.time() < end:
    if status.get("mode") == "running" and status.get("s_m") is not None and status["mission_t_s"] > 1.0:
        break
    time.sleep(0.01)
else:
    sys.exit("gateway never ran")
s_obst = status["s_m"] + 6.0
while time.time() < end and status.get("gamma") != 1:
    ev = {"schema_version": 1, "id": "user-box", "stamp_s": status["stamp_clock_s"], "s_m": s_obst,
          "lateral_m": 0.0, "width_m": 1.6, "height_m": 0.4, "length_m": 0.5, "kind": "box"}
    s.put("bitnaza/perception/obstacles", json.dumps(ev))
    time.sleep(0.05)
print("gamma", status.get("gamma"), "behaviour", status.get("behaviour"))
sub.undeclare(); token.undeclare(); s.close()
"""


def test_a_separate_zenoh_client_publishes_an_obstacle_and_the_service_reacts(tmp_path, vcan0):
    import subprocess
    import sys
    import threading

    from hil_gateway.hil import demo as demo_mod

    port = demo_mod.free_tcp_port()
    real_free = demo_mod.free_tcp_port
    demo_mod.free_tcp_port = lambda: port  # the client must know where the gateway listens
    out: dict = {}
    try:
        proc = subprocess.Popen(
            [sys.executable, "-c", CLIENT, f"tcp/127.0.0.1:{port}"], stdout=subprocess.PIPE, text=True
        )
        th = threading.Thread(target=lambda: out.update(stdout=proc.communicate(timeout=300)[0]))
        th.start()
        res = _demo(tmp_path, vcan0, "test1", duration_s=10.0, plots=False)
        th.join(timeout=300)
    finally:
        demo_mod.free_tcp_port = real_free
    assert proc.returncode == 0, out
    plans = res.gateway.controller.planner.plans
    assert "user-box" in plans and plans["user-box"].decision == "widen"
    assert res.metrics["gamma_active_s"] > 0.0
    assert "gamma 1" in out["stdout"]
    assert math.isfinite(res.metrics["max_abs_error_y_m"])


def test_realtime_test4_over_socketcan_straddles_both_obstacles(tmp_path, vcan0):
    """Test 4 in realtime over SocketCAN (the plant and the perception stand-in a separate process, on the
    one UML CPU): the perception's events arrive fresh (stamped from the plant's clock) and the robot
    widens over both obstacles; the gateway's control thread runs at the harness's SCHED_FIFO priority
    for the run and is back at SCHED_OTHER after it; metrics.json gives the per-period split (busy wall
    time, frame I/O, system calls) and the CPU clock's step. No timing asserts: the figures are reported
    (README "Performance").

    Whether the run completes depends on the machine: when the one guest CPU cannot carry gateway, plant
    and trace tap, the plant falls behind the wall clock and skips time (``lag_skipped_ms``; the world
    stands still while the gateway's clocks run on), a realtime closed loop no robot has. The robot must
    then stop safely, without a collision; with a plant that kept real time it must complete."""
    res = _demo(tmp_path, vcan0, "test4", clock="realtime", plant="bitnaza", plots=False, telemetry=False)
    m = res.metrics
    skipped_ms = res.plant.emulator_stats.get("lag_skipped_ms", 0)
    assert m["collisions"] == 0
    if skipped_ms == 0:
        assert m["completed"] and m["safe_stops"] == 0, m["safe_stop_events"]
        assert m["gamma_active_s"] > 1.0
    else:  # an overloaded harness: not a valid run of the controller, but the robot must end it stopped
        assert m["completed"] or m["safe_stops"] >= 1, (skipped_ms, m["safe_stop_events"])
    assert m["obstacle_events_accepted"] > 0 and m["obstacle_events_rejected"].get("stale", 0) == 0
    assert m["rt"]["sched_fifo"] == f"rt sched_fifo: ok: SCHED_FIFO priority {HARNESS_FIFO_PRIORITY}"
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    cpu = m["cpu_per_period_ms"]
    assert 0 < cpu["gateway_io_ms"] < cpu["gateway_busy_ms_mean"] < 20.0
    assert cpu["plant_io_ms"] > 0 and cpu["gateway_syscalls_per_period"] > 0
    assert m["rt"]["cpu_clock_step_ms"] > 0
