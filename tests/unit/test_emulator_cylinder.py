"""Cylinder model (cyclic synchronous position): velocity limit, stroke limits, hold when disabled."""

import numpy as np
import pytest

from hil_gateway.can.cia402 import Cia402State, Controlword
from plant_emulator.cylinder import CylinderConfig, CylinderDrive, follow_target


def test_follow_target_moves_at_velocity_limit_and_stops_at_stroke():
    pos = np.zeros(3)
    target = np.array([0.01, -1.0, 1.0])
    trace = []
    for _ in range(200):
        pos = follow_target(pos, target, 0.001, 0.05, -0.04, 0.06)
        trace.append(pos.copy())
    trace = np.array(trace)
    # 50 mm/s -> 0.05 mm per ms, for every cylinder until it arrives
    assert trace[9, 1] == pytest.approx(-0.0005)
    assert trace[99, 2] == pytest.approx(0.005)
    assert trace[-1, 0] == pytest.approx(0.01)  # reached after 0.2 s and stays
    assert trace[-1, 1] == pytest.approx(-0.01)
    for _ in range(2000):
        pos = follow_target(pos, target, 0.001, 0.05, -0.04, 0.06)
    assert pos[1] == pytest.approx(-0.04)  # stroke limits
    assert pos[2] == pytest.approx(0.06)
    assert np.all(np.abs(np.diff(trace, axis=0)) <= 0.05 * 0.001 + 1e-12)


def test_cylinder_drive_commands_only_when_enabled_and_holds_otherwise():
    c = CylinderDrive(
        node_id=10, leg=1, index=1, config=CylinderConfig(stroke_min_m=-0.05, stroke_max_m=0.05)
    )
    c.nmt_command(0x01, 10)
    c.receive_rpdo(Controlword.SHUTDOWN, 0.03, 0.0)
    c.sync(actual_m=0.002)
    assert c.target_m == 0.0  # not enabled: holds its power-on position
    c.receive_rpdo(Controlword.ENABLE_OPERATION, 0.03, 0.0)
    c.sync(actual_m=0.002)
    assert c.target_m == 0.03
    c.receive_rpdo(Controlword.SHUTDOWN, 0.03, 0.0)
    c.sync(actual_m=0.012)
    assert c.target_m == 0.012  # holds where it was


def test_cylinder_status_bits_and_quantisation():
    cfg = CylinderConfig(stroke_min_m=-0.05, stroke_max_m=0.05, position_resolution_m=1e-4)
    c = CylinderDrive(node_id=10, leg=1, index=1, config=cfg)
    c.nmt_command(0x01, 0)
    c.receive_rpdo(Controlword.ENABLE_OPERATION, 0.2, 0.0)
    c.receive_rpdo(Controlword.SHUTDOWN, 0.2, 0.0)
    c.sync(0.0)
    c.receive_rpdo(Controlword.ENABLE_OPERATION, 0.2, 0.0)
    c.sync(0.0)
    tp = c.sample(0.01234)
    assert tp.position_actual_m == pytest.approx(0.0123)
    assert tp.statusword & (1 << 11)  # internal limit: target beyond the stroke
    assert not tp.statusword & (1 << 10)
    assert c.sample(0.05).statusword & (1 << 10)  # reached the clamped target


def test_cylinder_timeout_faults_and_holds():
    c = CylinderDrive(node_id=10, leg=1, index=1, config=CylinderConfig(rpdo_timeout_s=0.05))
    c.nmt_command(0x01, 0)
    c.receive_rpdo(Controlword.SHUTDOWN, 0.01, 0.0)
    c.sync(0.0)
    c.receive_rpdo(Controlword.ENABLE_OPERATION, 0.01, 0.0)
    c.sync(0.0)
    assert c.check_timeout(0.1, actual_m=0.004) is True
    assert c.sm.state is Cia402State.FAULT
    assert c.target_m == 0.004


def test_bad_cylinder_config():
    with pytest.raises(ValueError, match="stroke_max_m"):
        CylinderConfig(stroke_min_m=0.1, stroke_max_m=0.0)
