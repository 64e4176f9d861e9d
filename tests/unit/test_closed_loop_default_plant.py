"""Seeded closed-loop runs on the default plant (``bitnaza``: parameters off nominal, drive lag, encoders,
SPAN-CPT errors and latency), judged on the plant's TRUE pose against the paper's bounds.

Short runs so CI stays fast; the 8-seed figures of the README come from ``hil-gateway sweep``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hil_gateway.hil.sensor_link import CanFeedback
from hil_gateway.hil.sim import run_closed_loop
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.scenario import load_scenario
from plant_emulator.profile import DEFAULT_PLANT_PROFILE

PARAMS = load_robot_params()
# the paper's Test 1 / Test 2 maxima (section 4): X, Y m, yaw deg
PAPER = {"test1": (0.042, 0.043, 1.78), "test2": (0.095, 0.086, 2.13)}


def test_the_default_plant_is_the_realistic_one() -> None:
    assert DEFAULT_PLANT_PROFILE == "bitnaza"


@pytest.mark.parametrize(("scenario", "seed"), [("test1", 3), ("test2", 5)])
def test_paper_tests_within_the_paper_bounds_on_the_true_pose(scenario: str, seed: int) -> None:
    sc = load_scenario(scenario)
    res = run_closed_loop(sc, PARAMS, seed=seed)
    m = res.metrics
    assert m["plant"]["profile"] == "bitnaza" and m["errors_measured_on"] == "plant"
    assert m["plant"]["ins_position_noise_m"] > 0 and m["plant"]["ins_latency_s"] > 0
    bx, by, byaw = PAPER[scenario]
    assert m["completed"], m
    assert m["max_abs_error_x_m"] <= bx and m["max_abs_error_y_m"] <= by, m
    assert m["max_abs_error_yaw_deg"] <= byaw, m
    assert m["collisions"] == 0 and m["overshoot_m"] <= 0.2


def test_noise_does_not_become_bang_bang_torque() -> None:
    """With INS noise and latency the torque stays smooth: no saturation, small cycle-to-cycle steps."""
    sc = load_scenario("test1")
    res = run_closed_loop(sc, PARAMS, duration_s=10.0, seed=1)
    u = res.log.arrays()["u"]
    du = np.abs(np.diff(u, axis=0))
    assert np.max(np.abs(u)) < 0.8 * 10.0
    assert float(np.percentile(du, 99)) < 0.5, float(np.percentile(du, 99))
    assert res.metrics["max_abs_slip"] < 0.05


# The late-detected wall, the legs gate, the detour, the pedestrian, start from rest and resume run on the
# default plant too: tests/unit/test_control_position.py (run_closed_loop's default profile).


def test_a_tight_arc_completes_within_10_cm() -> None:
    """90 deg arc of radius 3 m at 0.8 m/s (issue 9): the curvature step enters the horizon at speed."""
    res = run_closed_loop(load_scenario("arc_r3"), PARAMS, seed=2)
    m = res.metrics
    assert m["completed"], m
    assert m["max_abs_error_x_m"] < 0.1 and m["max_abs_error_y_m"] < 0.1, m
    assert m["fallbacks"] == 0 and m["max_abs_slip"] < 0.1, m


def test_a_100_m_ins_jump_is_rejected_and_the_torques_stay_within_1_nm(monkeypatch) -> None:
    """One INS solution 100 m off (north) mid-run: the estimator gates and counts it, and the commanded
    torques stay within 1 N m of the same seeded run without the jump."""
    sc = load_scenario("test1")
    clean = run_closed_loop(sc, PARAMS, duration_s=8.0, seed=4)
    orig = CanFeedback.ins
    seen: dict = {}

    def jumping(self, solution, now_s):
        if "estimator" not in seen and solution.stamp_s >= 5.0:
            solution = dataclasses.replace(solution, lat_deg=solution.lat_deg + 100.0 / 111_000.0)
            seen["estimator"] = self.estimator
        orig(self, solution, now_s)

    monkeypatch.setattr(CanFeedback, "ins", jumping)
    jumped = run_closed_loop(sc, PARAMS, duration_s=8.0, seed=4)
    assert seen["estimator"].counters.get("ins_gated", 0) == 1, seen["estimator"].counters
    u0, u1 = clean.log.arrays()["u"], jumped.log.arrays()["u"]
    assert u0.shape == u1.shape
    assert float(np.max(np.abs(u1 - u0))) < 1.0
    assert jumped.metrics["max_abs_error_x_m"] < 0.042 and jumped.metrics["fallbacks"] == 0
