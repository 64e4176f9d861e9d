"""Run log -> metrics.json and plots; the ``sim`` command end to end on a short run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil_gateway.cli import main
from hil_gateway.control.types import ControlCommand
from hil_gateway.hil.report import RunLog, compute_metrics, write_metrics, write_plots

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
    assert {p.name for p in pngs} == {"tracking.png", "path.png", "solve_time.png", "gamma.png"}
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
