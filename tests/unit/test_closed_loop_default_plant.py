"""Seeded closed-loop runs on the default plant (``bitnaza``: parameters off nominal, drive lag, encoders,
SPAN-CPT errors and latency), judged on the plant's TRUE pose against the paper's bounds.

Short runs so CI stays fast; the 8-seed figures of the README come from ``hil-gateway sweep``.
"""

from __future__ import annotations

import numpy as np
import pytest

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
