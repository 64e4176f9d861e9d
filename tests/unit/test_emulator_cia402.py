"""CiA 402 state machine and NMT of the emulated nodes."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil_gateway.can.cia402 import (
    Cia402State,
    Controlword,
    NmtState,
    decode_controlword,
    state_from_statusword,
)
from plant_emulator.cia402 import Cia402StateMachine, NmtStateMachine

S = Cia402State


def enabled() -> Cia402StateMachine:
    sm = Cia402StateMachine()
    sm.power_up()
    for cw in (Controlword.SHUTDOWN, Controlword.SWITCH_ON, Controlword.ENABLE_OPERATION):
        sm.apply_controlword(cw)
    return sm


def test_power_up_sequence_reaches_operation_enabled_with_standard_statuswords():
    sm = Cia402StateMachine()
    assert sm.state is S.NOT_READY_TO_SWITCH_ON
    assert sm.statusword() & 0x4F == 0x00
    sm.power_up()
    assert sm.state is S.SWITCH_ON_DISABLED
    assert sm.statusword() & 0x4F == 0x40
    sm.apply_controlword(Controlword.SHUTDOWN)
    assert sm.state is S.READY_TO_SWITCH_ON
    assert sm.statusword() & 0x6F == 0x21
    sm.apply_controlword(Controlword.SWITCH_ON)
    assert sm.state is S.SWITCHED_ON
    assert sm.statusword() & 0x6F == 0x23
    sm.apply_controlword(Controlword.ENABLE_OPERATION)
    assert sm.state is S.OPERATION_ENABLED
    assert sm.operation_enabled
    assert sm.statusword() & 0x6F == 0x27
    assert sm.statusword() & (1 << 4)  # voltage enabled


def test_enable_operation_is_ignored_from_switch_on_disabled():
    sm = Cia402StateMachine()
    sm.power_up()
    sm.apply_controlword(Controlword.ENABLE_OPERATION)
    assert sm.state is S.SWITCH_ON_DISABLED


def test_ready_to_switch_on_accepts_switch_on_plus_enable_directly():
    sm = Cia402StateMachine()
    sm.power_up()
    sm.apply_controlword(Controlword.SHUTDOWN)
    sm.apply_controlword(Controlword.ENABLE_OPERATION)
    assert sm.state is S.OPERATION_ENABLED


@pytest.mark.parametrize(
    "cw, expected",
    [
        (Controlword.SWITCH_ON, S.SWITCHED_ON),  # 5 disable operation
        (Controlword.SHUTDOWN, S.READY_TO_SWITCH_ON),  # 8
        (Controlword.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),  # 9
        (Controlword.QUICK_STOP, S.QUICK_STOP_ACTIVE),  # 11
    ],
)
def test_leaving_operation_enabled(cw, expected):
    sm = enabled()
    sm.apply_controlword(cw)
    assert sm.state is expected
    assert not sm.operation_enabled


def test_quick_stop_statusword_and_exits():
    sm = enabled()
    sm.apply_controlword(Controlword.QUICK_STOP)
    assert sm.statusword() & 0x6F == 0x07
    sm.apply_controlword(Controlword.ENABLE_OPERATION)  # 16
    assert sm.state is S.OPERATION_ENABLED
    sm.apply_controlword(Controlword.QUICK_STOP)
    sm.apply_controlword(Controlword.DISABLE_VOLTAGE)  # 12
    assert sm.state is S.SWITCH_ON_DISABLED


def test_fault_and_fault_reset_on_rising_edge_only():
    sm = enabled()
    sm.raise_fault(0x8250)
    assert sm.state is S.FAULT
    assert sm.error_code == 0x8250
    assert sm.statusword() & 0x4F == 0x08
    assert not sm.powered
    sm.apply_controlword(Controlword.ENABLE_OPERATION)  # ignored in FAULT
    assert sm.state is S.FAULT
    sm.apply_controlword(Controlword.FAULT_RESET)  # rising edge -> 15
    assert sm.state is S.SWITCH_ON_DISABLED
    assert sm.error_code == 0
    sm.raise_fault(0x1000)
    sm.apply_controlword(Controlword.FAULT_RESET)  # bit 7 still high: no edge
    assert sm.state is S.FAULT
    sm.apply_controlword(0)
    sm.apply_controlword(Controlword.FAULT_RESET)
    assert sm.state is S.SWITCH_ON_DISABLED


def test_decode_controlword_table():
    assert decode_controlword(0x06) is Controlword.SHUTDOWN
    assert decode_controlword(0x07) is Controlword.SWITCH_ON
    assert decode_controlword(0x0F) is Controlword.ENABLE_OPERATION
    assert decode_controlword(0x00) is Controlword.DISABLE_VOLTAGE
    assert decode_controlword(0x0D) is Controlword.DISABLE_VOLTAGE  # bit 1 low wins
    assert decode_controlword(0x02) is Controlword.QUICK_STOP
    assert decode_controlword(0x0B) is Controlword.QUICK_STOP
    assert decode_controlword(0x80, 0x00) is Controlword.FAULT_RESET
    assert decode_controlword(0x8F, 0x80) is None


def test_nmt_states_and_pdo_gate():
    nmt = NmtStateMachine(node_id=5)
    assert nmt.state is NmtState.PRE_OPERATIONAL and not nmt.pdo_enabled
    nmt.apply(0x01, 6)  # another node
    assert nmt.state is NmtState.PRE_OPERATIONAL
    nmt.apply(0x01, 5)
    assert nmt.pdo_enabled and nmt.state.value == 0x05
    nmt.apply(0x02, 0)  # broadcast stop
    assert nmt.state is NmtState.STOPPED and not nmt.pdo_enabled
    nmt.apply(0x80, 0)
    assert nmt.state is NmtState.PRE_OPERATIONAL
    nmt.boot_pending = False
    assert nmt.apply(0x81, 5) is True
    assert nmt.boot_pending and nmt.state is NmtState.PRE_OPERATIONAL
    with pytest.raises(ValueError, match="NMT command"):
        nmt.apply(0x33, 5)


controlwords = st.sampled_from([0x00, 0x02, 0x06, 0x07, 0x0F, 0x80, 0x0B, 0x86, 0x8F]) | st.integers(
    0, 0xFFFF
)


@given(st.lists(st.one_of(controlwords, st.just(-1)), max_size=40))
def test_any_command_sequence_keeps_a_valid_statusword(seq):
    """Random controlwords and faults (-1): the statusword always codes the current state, and only
    OPERATION ENABLED reports bit 2 without bit 3 (the drive never claims to be enabled when it is not)."""
    sm = Cia402StateMachine()
    sm.power_up()
    for cw in seq:
        if cw < 0:
            sm.raise_fault(0x1000)
        else:
            sm.apply_controlword(cw)
        sw = sm.statusword()
        assert state_from_statusword(sw) is sm.state  # the gateway's decoder reads the slave's state
        assert (sw & 0x4F == 0x07 or sw & 0x6F == 0x27) == (
            sm.state in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE)
        )
        assert sm.operation_enabled == (sm.state is S.OPERATION_ENABLED)
