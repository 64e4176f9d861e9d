"""The embedded demo (python-can virtual, zenoh on loopback, lockstep): a short run end to end."""

from __future__ import annotations

import json

import can

from hil_gateway.hil.demo import TRACE_NAME, DemoOptions, run_demo
from hil_gateway.hil.plant_side import Fault


def test_short_embedded_demo_writes_the_report(tmp_path):
    res = run_demo(
        DemoOptions(scenario="test1", out=tmp_path, duration_s=2.0, faults=[Fault(1.0, "bad_crc")])
    )
    m = json.loads((tmp_path / "metrics.json").read_text())
    for key in (
        "scenario",
        "max_abs_error_x_m",
        "max_abs_error_y_m",
        "max_abs_error_yaw_deg",
        "solve_ms_median",
        "solve_ms_p99",
        "cycles",
        "gamma_active_s",
        "completed",
        "deadline_misses",
        "frame_errors",
        "collisions",
        "safe_stops",
    ):
        assert key in m, key
    assert m["scenario"] == "test1" and m["cycles"] >= 95  # 2 s at 20 ms, after start-up
    assert m["safe_stops"] == 0 and m["collisions"] == 0
    assert m["frame_errors_by_reason"] == {"bad_crc": 1} and m["frame_errors"] == 1
    assert m["max_abs_error_y_m"] < 0.05
    assert not m["completed"]  # 2 s of a 26 s scenario: the end of the path is not reached
    for png in (
        "tracking.png",
        "path.png",
        "solve_time.png",
        "wheels.png",
        "estimate.png",
        "bus.png",
        "legs.png",
    ):
        assert (tmp_path / png).stat().st_size > 10_000, png
    # the trace holds both directions: the gateway's SYNC and RPDOs, the plant's TPDOs and INS
    ids = {msg.arbitration_id for msg in can.LogReader(tmp_path / TRACE_NAME)}
    assert {0x080, 0x201, 0x181, 0x281, 0x211, 0x191, 0x120} <= ids
    assert any(i > 0x7FF for i in ids)  # 29-bit INS frames
    assert res.gateway.supervisor.mode.value == "shutdown" and res.gateway.disabled
