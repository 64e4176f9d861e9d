"""Wheel drive model: torque only in OPERATION ENABLED, saturation, slew, encoder, RPDO timeout."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil_gateway.can.cia402 import Cia402State, Controlword, EmcyCode
from plant_emulator.drive import DriveConfig, WheelDrive


def operational(**cfg) -> WheelDrive:
    d = WheelDrive(node_id=1, config=DriveConfig(**cfg))
    d.nmt_command(0x01, 0)
    return d


def enable(d: WheelDrive, t: float = 0.0, torque: float = 0.0) -> None:
    for cw in (Controlword.SHUTDOWN, Controlword.ENABLE_OPERATION):
        d.receive_rpdo(cw, torque, t)
        d.sync()


def test_no_pdo_before_nmt_start():
    d = WheelDrive(node_id=1)
    assert d.receive_rpdo(Controlword.SHUTDOWN, 1.0, 0.0) is False
    d.sync()
    assert d.sm.state is Cia402State.SWITCH_ON_DISABLED


def test_torque_applied_only_when_operation_enabled():
    d = operational()
    d.receive_rpdo(Controlword.SHUTDOWN, 5.0, 0.0)
    d.sync()
    assert d.update(0.01) == 0.0
    d.receive_rpdo(Controlword.ENABLE_OPERATION, 5.0, 0.0)
    assert d.update(0.01) == 0.0  # RPDO buffered until SYNC
    d.sync()
    assert d.update(0.001) > 0.0


def test_saturation_and_rate_limit():
    d = operational(max_torque_nm=10.0, torque_rate_limit_nm_per_s=1000.0)
    enable(d, torque=25.0)
    out = [d.update(0.001) for _ in range(15)]
    assert out[0] == pytest.approx(1.0)
    assert out[4] == pytest.approx(5.0)
    assert max(out) == pytest.approx(10.0)  # saturated
    d.receive_rpdo(Controlword.ENABLE_OPERATION, -10.0, 0.0)
    d.sync()
    assert d.update(0.001) == pytest.approx(9.0)


def test_disable_drops_torque_at_once():
    d = operational()
    enable(d, torque=8.0)
    for _ in range(20):
        d.update(0.001)
    d.receive_rpdo(Controlword.SHUTDOWN, 8.0, 0.02)
    d.sync()
    assert d.update(0.001) == 0.0


def test_encoder_position_and_velocity_are_quantised():
    d = operational(encoder_counts_per_rev=1000, gear_ratio=10.0)
    d.sample(0.0)
    for _ in range(20):
        d.rotate(0.001, 1.0)  # wheel 1 rad/s -> motor 10 rad/s -> 0.2 rad in 20 ms
    tp = d.sample(0.02)
    assert tp.position_counts == math.floor(0.2 / (2 * math.pi) * 1000)
    assert tp.position_actual_rad == pytest.approx(tp.position_counts * 2 * math.pi / 1000)
    assert tp.velocity_actual_rad_s == pytest.approx(tp.position_counts * 2 * math.pi / 1000 / 0.02)
    assert abs(tp.velocity_actual_rad_s - 10.0) <= 2 * math.pi / 1000 / 0.02 + 1e-9


def test_rpdo_timeout_faults_and_zeroes_torque():
    d = operational(rpdo_timeout_s=0.05)
    enable(d, t=0.0, torque=6.0)
    for _ in range(10):
        d.update(0.001)
    assert d.check_timeout(0.04) is False
    assert d.torque_actual_nm > 0
    assert d.check_timeout(0.051) is True
    assert d.sm.state is Cia402State.FAULT
    assert d.sm.error_code == EmcyCode.RPDO_TIMEOUT
    assert d.torque_actual_nm == 0.0
    assert d.update(0.001) == 0.0
    assert d.sample(0.06).statusword & 0x4F == 0x08
    assert d.faults == 1


def test_no_timeout_while_disabled():
    d = operational(rpdo_timeout_s=0.05)
    d.receive_rpdo(Controlword.SHUTDOWN, 0.0, 0.0)
    d.receive_rpdo(0x00, 0.0, 0.0)  # disable voltage -> stays switch on disabled
    d.sync()
    assert d.check_timeout(10.0) is False


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="rpdo_timeout_s"):
        DriveConfig(rpdo_timeout_s=0.0)
    with pytest.raises(ValueError, match="max_torque_nm"):
        DriveConfig(max_torque_nm=-1.0)


@given(
    st.lists(
        st.tuples(st.sampled_from([0x06, 0x07, 0x0F, 0x00, 0x02, 0x80]), st.floats(-30.0, 30.0)),
        min_size=1,
        max_size=30,
    )
)
def test_torque_is_bounded_slewed_and_only_in_operation_enabled(commands):
    d = operational(max_torque_nm=10.0, torque_rate_limit_nm_per_s=1000.0)
    prev = 0.0
    for cw, torque in commands:
        d.receive_rpdo(cw, torque, 0.0)
        d.sync()
        for _ in range(3):
            out = d.update(0.001)
            assert abs(out) <= 10.0 + 1e-12
            if d.sm.operation_enabled:
                assert abs(out - prev) <= 1.0 + 1e-9  # 1000 N m/s over 1 ms
            else:
                assert out == 0.0
            prev = out
