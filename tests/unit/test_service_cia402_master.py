"""CiA 402 master: statusword decoding, the enable sequence against a model drive, fault reset, disable."""

from __future__ import annotations

import pytest

from hil_gateway.can.cia402 import Cia402State, Controlword, state_from_statusword
from hil_gateway.service.cia402_master import Cia402Master

S = Cia402State


@pytest.mark.parametrize(
    ("sw", "state"),
    [
        (0x0000, S.NOT_READY_TO_SWITCH_ON),
        (0x0250, S.SWITCH_ON_DISABLED),
        (0x0231, S.READY_TO_SWITCH_ON),
        (0x0233, S.SWITCHED_ON),
        (0x0237, S.OPERATION_ENABLED),
        (0x0217, S.QUICK_STOP_ACTIVE),
        (0x021F, S.FAULT_REACTION_ACTIVE),
        (0x0218, S.FAULT),
        (0x0208, S.FAULT),
        (None, S.UNKNOWN),
    ],
)
def test_statusword_decoding(sw, state):
    assert state_from_statusword(sw) is state


class ModelDrive:
    """The CiA 402 device state machine's transitions the master relies on (written from the standard)."""

    SW = {
        S.SWITCH_ON_DISABLED: 0x40,
        S.READY_TO_SWITCH_ON: 0x21,
        S.SWITCHED_ON: 0x23,
        S.OPERATION_ENABLED: 0x27,
        S.FAULT: 0x08,
    }

    def __init__(self):
        self.state = S.SWITCH_ON_DISABLED
        self.last_cw = 0

    def apply(self, cw: int) -> None:
        st = self.state
        if st is S.FAULT:
            if cw & 0x80 and not self.last_cw & 0x80:
                self.state = S.SWITCH_ON_DISABLED
        elif cw & 0x02 == 0:  # disable voltage
            self.state = S.SWITCH_ON_DISABLED
        elif cw & 0x0F == 0x06:
            self.state = S.READY_TO_SWITCH_ON
        elif cw & 0x0F == 0x07 and st in (S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED):
            self.state = S.SWITCHED_ON
        elif cw & 0x0F == 0x0F and st in (S.SWITCHED_ON, S.OPERATION_ENABLED):
            self.state = S.OPERATION_ENABLED
        self.last_cw = cw

    @property
    def statusword(self) -> int:
        return self.SW[self.state]


def _cycle(master: Cia402Master, drives: dict[str, ModelDrive]) -> list[int]:
    cws = []
    for name, d in drives.items():
        master.on_statusword(name, d.statusword)
        cw = master.controlword(name)
        cws.append(cw)
        d.apply(cw)
    return cws


def test_enable_sequence_reaches_operation_enabled_in_three_cycles():
    drives = {f"drive{i}": ModelDrive() for i in range(1, 5)}
    m = Cia402Master.for_nodes([(n, i + 1) for i, n in enumerate(drives)])
    seq = [_cycle(m, drives)[0] for _ in range(3)]
    assert seq == [Controlword.SHUTDOWN, Controlword.SWITCH_ON, Controlword.ENABLE_OPERATION]
    for d in drives.values():
        m.on_statusword("drive1", d.statusword)
    assert all(d.state is S.OPERATION_ENABLED for d in drives.values())
    _cycle(m, drives)
    assert m.all_enabled and m.faulted == []


def test_fault_reset_is_a_rising_edge_then_re_enables():
    drives = {"drive1": ModelDrive(), "drive2": ModelDrive()}
    m = Cia402Master.for_nodes([("drive1", 1), ("drive2", 2)])
    for _ in range(4):
        _cycle(m, drives)
    drives["drive2"].state = S.FAULT
    _cycle(m, drives)
    assert m.faulted == ["drive2"] and not m.all_enabled
    assert drives["drive2"].state is S.FAULT  # no reset without being told
    m.request_fault_reset()
    cws = [_cycle(m, drives)[1] for _ in range(2)]
    assert cws == [Controlword.DISABLE_VOLTAGE, Controlword.FAULT_RESET]
    for _ in range(4):
        _cycle(m, drives)
    assert m.all_enabled


def test_disable_takes_every_node_out_of_operation_enabled():
    drives = {"drive1": ModelDrive()}
    m = Cia402Master.for_nodes([("drive1", 1)])
    for _ in range(4):
        _cycle(m, drives)
    assert m.all_enabled
    m.want_enabled = False
    for _ in range(3):
        _cycle(m, drives)
    assert drives["drive1"].state is S.READY_TO_SWITCH_ON and m.all_disabled


def test_nmt_start_is_rate_limited_until_all_operational():
    m = Cia402Master.for_nodes([("a", 1), ("b", 2)], nmt_retry_s=0.5)
    assert m.nmt_start_due(0.0)
    assert not m.nmt_start_due(0.2)
    assert m.nmt_start_due(0.5)
    m.on_heartbeat("a", 0x05)
    m.on_heartbeat("b", 0x05)
    assert not m.nmt_start_due(2.0)
