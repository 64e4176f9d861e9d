"""Contract: the gateway's CiA 402 master against the emulator's real slaves, over the real codec frames.

The master (``hil_gateway.service.cia402_master.Cia402Master``) and the emulator's nodes
(``plant_emulator.drive.WheelDrive``, ``plant_emulator.cylinder.CylinderDrive``) exchange NMT, RPDO1
(controlword), SYNC, TPDO1 (statusword) and heartbeat frames each cycle, encoded and decoded by the codec
as on the bus. Also: the statusword decoding of every state and the single definition of the protocol.
"""

from __future__ import annotations

import enum

import can
import pytest

import hil_gateway.can.cia402 as proto
import hil_gateway.can.codec as codec_module
import hil_gateway.service.cia402_master as master_module
import plant_emulator.bench as bench_module
import plant_emulator.cia402 as slave_module
import plant_emulator.cylinder as cylinder_module
import plant_emulator.drive as drive_module
import plant_emulator.emulator as emulator_module
from hil_gateway.can.cia402 import (
    STATUSWORD_OF_STATE,
    Cia402State,
    Controlword,
    EmcyCode,
    NmtState,
    Statusword,
    state_from_statusword,
)
from hil_gateway.can.codec import Codec
from hil_gateway.can.config import load_can_config
from hil_gateway.service.cia402_master import Cia402Master
from plant_emulator.cylinder import CylinderDrive
from plant_emulator.drive import WheelDrive

S = Cia402State
PERIOD_S = 0.02
TORQUE_NM = 1.5  # what the master's side commands while a drive is enabled
POSITION_M = 0.01  # cylinder target while enabled


class Loop:
    """One drive and one cylinder of the emulator behind the gateway's master, frames through the codec."""

    def __init__(self) -> None:
        self.cfg = load_can_config()
        self.gw_codec = Codec(self.cfg)  # gateway side
        self.emu_codec = Codec(self.cfg)  # emulator side
        self.drive = WheelDrive(node_id=self.gw_codec.drive_node(1))
        self.cyl = CylinderDrive(node_id=self.gw_codec.cylinder_node(1, 1), leg=1, index=1)
        self.master = Cia402Master.for_nodes(
            [("drive1", self.drive.node_id), ("leg1.cyl1", self.cyl.node_id)]
        )
        self.t_s = 0.0
        self.cyl_actual_m = 0.0
        self.received_cw: dict[str, list[int]] = {"drive1": [], "leg1.cyl1": []}  # as the slaves decoded them
        self.slave_states: list[S] = []  # the drive's state after each SYNC

    def _to_emulator(self, msg: can.Message, bus: str):
        d = self.emu_codec.decode(msg, bus)
        assert d is not None, self.emu_codec.errors
        return d

    def _to_gateway(self, msg: can.Message, bus: str):
        d = self.gw_codec.decode(msg, bus)
        assert d is not None, self.gw_codec.errors
        return d

    def cycle(self) -> None:
        """One control period, as the gateway runs it: NMT if due, RPDOs, SYNC, then the nodes' TPDO1 and
        heartbeat back to the master."""
        m, c = self.master, self.gw_codec
        dbus, cbus = self.cfg.drives.bus, self.cfg.cylinders.bus
        if m.nmt_start_due(self.t_s):
            for bus in (dbus, cbus):
                d = self._to_emulator(c.encode_nmt(proto.NmtCommand.START, 0), bus)
                node = self.drive if bus == dbus else self.cyl
                node.nmt_command(d.signals["command"], d.signals["target_node"])
        cw = m.controlword("drive1")
        torque = TORQUE_NM if m.nodes["drive1"].state.value == "operation_enabled" else 0.0
        d = self._to_emulator(c.encode_drive_command(self.drive.node_id, cw, torque), dbus)
        if self.drive.receive_rpdo(d.signals["controlword"], d.signals["torque_nm"], self.t_s):
            self.received_cw["drive1"].append(d.signals["controlword"])
        cw = m.controlword("leg1.cyl1")
        d = self._to_emulator(c.encode_cylinder_command(self.cyl.node_id, cw, POSITION_M), cbus)
        if self.cyl.receive_rpdo(d.signals["controlword"], d.signals["position_m"], self.t_s):
            self.received_cw["leg1.cyl1"].append(d.signals["controlword"])
        for bus in (dbus, cbus):
            assert self._to_emulator(c.encode_sync(), bus).kind == "sync"
        self.drive.sync()
        self.cyl.sync(self.cyl_actual_m)
        self.t_s += PERIOD_S
        self.drive.update(PERIOD_S)
        self.slave_states.append(self.drive.sm.state)
        e = self.emu_codec
        if self.drive.nmt.pdo_enabled:
            tp = self.drive.sample(self.t_s)
            d = self._to_gateway(
                e.encode_drive_status(self.drive.node_id, tp.statusword, tp.torque_actual_nm), dbus
            )
            m.on_statusword("drive1", d.signals["statusword"])
        if self.cyl.nmt.pdo_enabled:
            tp = self.cyl.sample(self.cyl_actual_m)
            d = self._to_gateway(
                e.encode_cylinder_status(self.cyl.node_id, tp.statusword, tp.position_actual_m), cbus
            )
            m.on_statusword("leg1.cyl1", d.signals["statusword"])
        for name, node, bus in (("drive1", self.drive, dbus), ("leg1.cyl1", self.cyl, cbus)):
            d = self._to_gateway(e.encode_heartbeat(node.node_id, int(node.heartbeat_state)), bus)
            m.on_heartbeat(name, d.signals["state"])

    def run_until(self, done, max_cycles: int = 20) -> int:
        """Cycles until ``done()`` holds; the count (fails beyond ``max_cycles``)."""
        for k in range(1, max_cycles + 1):
            self.cycle()
            if done():
                return k
        pytest.fail(f"not reached within {max_cycles} cycles; master: {self.master.states()}")


def test_master_brings_the_emulator_nodes_up_resets_a_fault_and_disables():
    loop = Loop()
    m, drive, cyl = loop.master, loop.drive, loop.cyl
    # power-on: SWITCH ON DISABLED, NMT pre-operational; the master knows nothing yet
    assert drive.sm.state is S.SWITCH_ON_DISABLED and drive.heartbeat_state is NmtState.PRE_OPERATIONAL
    assert m.nodes["drive1"].state is S.UNKNOWN and not m.all_enabled

    loop.run_until(lambda: m.all_enabled)
    assert drive.sm.state is S.OPERATION_ENABLED and cyl.sm.state is S.OPERATION_ENABLED
    assert drive.heartbeat_state is NmtState.OPERATIONAL and not m.nmt_start_due(loop.t_s + 10.0)
    # the slaves walked the CiA 402 enable path: shutdown, switch on, enable operation
    for name in ("drive1", "leg1.cyl1"):
        steps = [cw for cw in loop.received_cw[name] if cw != Controlword.DISABLE_VOLTAGE]
        assert steps[:3] == [Controlword.SHUTDOWN, Controlword.SWITCH_ON, Controlword.ENABLE_OPERATION]
    loop.cycle()
    assert drive.torque_actual_nm == pytest.approx(TORQUE_NM)  # enabled: the commanded torque is produced
    assert cyl.target_m == pytest.approx(POSITION_M)

    # a fault in the drive: the master sees FAULT and does not reset it on its own
    drive.fault(EmcyCode.CONTINUOUS_OVER_CURRENT)
    loop.cycle()
    assert m.faulted == ["drive1"] and not m.all_enabled
    assert m.nodes["leg1.cyl1"].state is S.OPERATION_ENABLED
    for _ in range(3):
        loop.cycle()
    assert drive.sm.state is S.FAULT and drive.sm.error_code == EmcyCode.CONTINUOUS_OVER_CURRENT
    assert drive.torque_actual_nm == 0.0

    # fault reset: bit 7 low, then its rising edge; the drive returns and is re-enabled
    m.request_fault_reset()
    n_before = len(loop.received_cw["drive1"])
    loop.slave_states.clear()
    loop.run_until(lambda: m.all_enabled)
    sent = loop.received_cw["drive1"][n_before:]
    assert sent[:2] == [Controlword.DISABLE_VOLTAGE, Controlword.FAULT_RESET]
    assert S.SWITCH_ON_DISABLED in loop.slave_states  # transition 15
    assert drive.sm.state is S.OPERATION_ENABLED and drive.sm.error_code == 0 and m.faulted == []
    assert EmcyCode.NO_ERROR in drive.emcy_queue  # the emulator announces the cleared fault

    # disable: every node leaves OPERATION ENABLED, the drive produces no torque any more
    m.want_enabled = False
    loop.run_until(lambda: m.all_disabled)
    for node in (drive, cyl):
        assert node.sm.state not in (S.OPERATION_ENABLED, S.SWITCHED_ON)
        assert not node.sm.operation_enabled
    loop.cycle()
    assert drive.torque_actual_nm == 0.0 and m.all_disabled and not m.nmt_start_due(loop.t_s + 10.0)


# CiA 402 table "statusword state coding", written out here from the standard (state bits 0-3, 5, 6)
CIA402_CODING = {
    S.NOT_READY_TO_SWITCH_ON: 0x00,
    S.SWITCH_ON_DISABLED: 0x40,
    S.READY_TO_SWITCH_ON: 0x21,
    S.SWITCHED_ON: 0x23,
    S.OPERATION_ENABLED: 0x27,
    S.QUICK_STOP_ACTIVE: 0x07,
    S.FAULT_REACTION_ACTIVE: 0x0F,
    S.FAULT: 0x08,
}
OTHER_BITS = (
    Statusword.VOLTAGE_ENABLED | Statusword.WARNING | Statusword.REMOTE,
    Statusword.TARGET_REACHED | Statusword.INTERNAL_LIMIT | 0xF000,
)


@pytest.mark.parametrize("state", list(CIA402_CODING), ids=lambda s: s.value)
def test_state_from_statusword_reads_every_state(state):
    assert STATUSWORD_OF_STATE[state] == CIA402_CODING[state]
    sw = STATUSWORD_OF_STATE[state]
    assert state_from_statusword(sw) is state
    for extra in OTHER_BITS:  # bits outside the state coding do not change the state
        assert state_from_statusword(sw | extra) is state


def test_state_from_statusword_without_a_state():
    assert state_from_statusword(None) is S.UNKNOWN
    assert set(STATUSWORD_OF_STATE) == set(S) - {S.UNKNOWN}
    coded = {sw & 0x7F for sw in range(0x80) if state_from_statusword(sw) is not S.UNKNOWN}
    assert 0x01 not in coded and 0x25 not in coded  # bit patterns the standard gives no state


def test_the_protocol_is_defined_once():
    """Master, slaves and the codec use the definitions of hil_gateway.can.cia402, and define none."""
    assert master_module.Cia402State is proto.Cia402State
    assert master_module.Controlword is proto.Controlword
    assert slave_module.Controlword is proto.Controlword and slave_module.NmtState is proto.NmtState
    assert slave_module.decode_controlword is proto.decode_controlword
    assert type(slave_module.Cia402StateMachine().state) is proto.Cia402State
    assert codec_module.NMT_COMMAND_NAMES is proto.NMT_COMMAND_NAMES
    assert codec_module.NMT_STATE_NAMES is proto.NMT_STATE_NAMES
    modules = (
        master_module,
        slave_module,
        drive_module,
        cylinder_module,
        emulator_module,
        bench_module,
        codec_module,
    )
    for module in modules:
        for name, value in vars(module).items():
            if isinstance(value, type) and issubclass(value, enum.Enum):
                assert value.__module__ in (proto.__name__, "enum"), f"{module.__name__}.{name} is an enum"
    for module in (master_module, slave_module):
        own = [
            n
            for n, v in vars(module).items()
            if n.isupper() and isinstance(v, int) and not isinstance(v, enum.Enum | bool)
        ]
        assert own == [], f"{module.__name__} defines protocol constants {own}"
