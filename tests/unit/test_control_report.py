"""Run log -> metrics.json and plots; the ``sim`` command end to end on a short run."""

from __future__ import annotations

import json

import can
import numpy as np
import pytest

from hil_gateway.cli import main
from hil_gateway.control.types import ControlCommand
from hil_gateway.hil.report import RunLog, completion_metrics, compute_metrics, write_metrics, write_plots

REQUIRED = {
    "scenario",
    "max_abs_error_x_m",
    "max_abs_error_y_m",
    "max_abs_error_yaw_deg",
    "solve_ms_median",
    "solve_ms_p99",
    "cycles",
    "gamma_active_s",
    "completed",
}


def cmd(err, gamma=0, ok=True, solve_s=0.001) -> ControlCommand:
    return ControlCommand(
        motor_torque_nm=np.full(4, 0.1),
        steering_rad=np.zeros(4),
        track_m=1.4,
        body_raise_m=0.0,
        gamma=gamma,
        behaviour="widen" if gamma else "track",
        solve_s=solve_s,
        solver_ok=ok,
        tracking_error=np.array(err, float),
        info={"x_ref": np.zeros(3), "n_eff": 60},
    )


def test_metrics_from_a_known_log(tmp_path):
    log = RunLog(scenario="s", controller="no1", solver="rti")
    errs = [(0.01, -0.02, 0.001), (-0.03, 0.005, -0.002), (0.0, 0.0, np.deg2rad(1.5))]
    for k, e in enumerate(errs):
        log.add(0.02 * k, np.zeros(10), cmd(e, gamma=int(k == 1), ok=k != 2, solve_s=0.001 * (k + 1)))
    m = compute_metrics(log, "s", completed=True, dt_s=0.02, collisions=0)
    assert REQUIRED <= set(m)
    assert m["max_abs_error_x_m"] == pytest.approx(0.03)
    assert m["max_abs_error_y_m"] == pytest.approx(0.02)
    assert m["max_abs_error_yaw_deg"] == pytest.approx(1.5)
    assert m["cycles"] == 3 and m["fallbacks"] == 1
    assert m["gamma_active_s"] == pytest.approx(0.02)
    assert m["solve_ms_median"] == pytest.approx(2.0)
    assert m["peak_error_lateral_gamma1_m"] == pytest.approx(0.005)  # x_ref yaw 0: lateral = Y error
    path = write_metrics(m, tmp_path)
    assert json.loads(path.read_text())["scenario"] == "s"
    pngs = write_plots(log, tmp_path)
    assert {p.name for p in pngs} == {"tracking.png", "path.png", "solve_time.png", "wheels.png", "gamma.png"}
    assert all(p.stat().st_size > 10_000 for p in pngs)


def test_sim_command_writes_metrics_and_plots(tmp_path, capsys):
    rc = main(["sim", "--scenario", "test2", "--duration", "1.0", "--plant", "ideal", "--out", str(tmp_path)])
    assert rc == 1  # a 1 s run does not reach the end of the path: not completed
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert REQUIRED <= set(m) and m["cycles"] == 50 and m["completed"] is False
    assert m["collisions"] == 0 and m["max_abs_error_y_m"] < 0.01
    assert (tmp_path / "tracking.png").exists() and (tmp_path / "gamma.png").exists()
    log = np.load(tmp_path / "run_log.npz")
    assert log["x"].shape == (50, 10) and log["u"].shape == (50, 4) and log["behaviour"][0] == "track"


def test_sim_command_rejects_a_bad_scenario(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nduration_s = 1.0\n')
    assert main(["sim", "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "[[path]]" in capsys.readouterr().err


def _approach(t, s_end, overshoot=0.0, v_end=0.0):
    """A synthetic true trajectory: drives to s_end (+ overshoot, then back), final speed v_end."""
    s = np.minimum(t, s_end + overshoot)
    back = t > s_end + overshoot
    s = np.where(back, np.maximum(s_end + overshoot - (t - (s_end + overshoot)), s_end), s)
    v = np.where(s < s_end + overshoot, 1.0, 0.0)
    v[-1] = v_end
    return s, v


def test_completion_metrics_from_a_true_trajectory():
    t = np.arange(0.0, 20.0, 0.02)
    L = 10.0
    s, v = _approach(t, L)
    m = completion_metrics(t, s, v, np.zeros_like(t), L)
    assert m["completed"] and m["overshoot_m"] == 0.0 and m["final_distance_m"] == pytest.approx(0.0)
    # ends at the end, but went 0.5 m past it on the way: not complete (before: complete)
    s, v = _approach(t, L, overshoot=0.5)
    m = completion_metrics(t, s, v, np.zeros_like(t), L)
    assert not m["completed"] and m["overshoot_m"] == pytest.approx(0.5)
    assert m["final_distance_m"] == pytest.approx(0.0, abs=0.03)
    # at the end but still rolling at 0.1 m/s
    s, v = _approach(t, L, v_end=0.1)
    assert not completion_metrics(t, s, v, np.zeros_like(t), L)["completed"]
    # 0.3 m short, at rest (before: complete within 0.5 m)
    s, v = _approach(t, L - 0.3)
    m = completion_metrics(t, s, v, np.zeros_like(t), L)
    assert not m["completed"] and m["final_distance_m"] == pytest.approx(0.3)
    # 0.15 m short at rest: within 0.2 m
    s, v = _approach(t, L - 0.15)
    assert completion_metrics(t, s, v, np.zeros_like(t), L)["completed"]
    # slip above the bound during 11 cycles of 20 ms
    slip = np.zeros_like(t)
    slip[100:111] = 0.3
    slip[200] = 0.05
    m = completion_metrics(t, *_approach(t, L), slip, L, slip_bound=0.1)
    assert m["slip_over_bound_s"] == pytest.approx(11 * 0.02)
    assert not completion_metrics([], [], [], [], L)["completed"]


def test_estimate_plot_when_an_estimator_stood_between_plant_and_controller(tmp_path):
    log = RunLog(scenario="s", controller="no1", solver="rti")
    for k in range(5):
        true = np.zeros(10)
        est = true.copy()
        est[:3] = [0.01 * k, -0.005, 0.001]
        log.add(0.02 * k, true, cmd((0.0, 0.0, 0.0)), measured=est, measured_std=[0.01, 0.01, 0.001])
    a = log.arrays()
    assert a["x_std"].shape == (5, 3) and np.all(a["x_std"][:, 0] == 0.01)
    names = {p.name for p in write_plots(log, tmp_path)}
    assert "estimate.png" in names
    log0 = RunLog()
    log0.add(0.0, np.zeros(10), cmd((0.0, 0.0, 0.0)))
    assert np.all(np.isnan(log0.arrays()["x_std"]))  # no estimator: no covariance, no estimate plot
    assert "estimate.png" not in {p.name for p in write_plots(log0, tmp_path / "b")}


def test_bus_load_per_cycle_counts_each_frame_between_syncs(tmp_path):
    from hil_gateway.can.busload import frame_bits
    from hil_gateway.hil.bus_plot import bus_load_per_cycle
    from hil_gateway.traces.record import TraceRecorder

    trace = tmp_path / "t.log"
    with TraceRecorder(trace) as rec:
        t = 0.0
        for _ in range(3):
            for ch, can_id, n in (
                ("can0", 0x080, 0),
                ("can0", 0x181, 8),
                ("can1", 0x191, 4),
                ("can1", 0x191, 4),
            ):
                t += 0.001
                rec.on_message_received(
                    can.Message(
                        timestamp=t, arbitration_id=can_id, data=bytes(n), channel=ch, is_extended_id=False
                    )
                )
    load = bus_load_per_cycle(trace, {"can0": 500_000}, "can0", 0.02)
    assert len(load["can0"]) == 3 and len(load["can1"]) == 3
    assert load["can0"][1] == pytest.approx(100 * (frame_bits(0) + frame_bits(8)) / (500_000 * 0.02))
    assert load["can1"][2] == pytest.approx(100 * 2 * frame_bits(4) / (1_000_000 * 0.02))  # default 1 Mbit/s
