"""CiA 402 (IEC 61800-7-201) device state machine and CiA 301 NMT state of one emulated node.

Pure logic, no bus and no clock: the caller feeds controlwords and NMT commands and reads the statusword.
The state machine follows the "power drive system" finite state automaton of CiA 402 (transitions 0..16)
on the shared protocol definitions of ``hil_gateway.can.cia402`` (states, statusword coding, controlword
decoding, NMT states and commands); see docs/plant-emulator.md for the simplifications (quick stop option
code, immediate fault reaction).
"""

from __future__ import annotations

from dataclasses import dataclass

from hil_gateway.can.cia402 import (
    STATUSWORD_OF_STATE,
    Cia402State,
    Controlword,
    EmcyCode,
    NmtCommand,
    NmtState,
    Statusword,
    decode_controlword,
)

# States in which the power stage is on (main voltage applied to the motor: statusword bit 4)
_POWERED = frozenset(
    {
        Cia402State.READY_TO_SWITCH_ON,
        Cia402State.SWITCHED_ON,
        Cia402State.OPERATION_ENABLED,
        Cia402State.QUICK_STOP_ACTIVE,
    }
)


_S, _C = Cia402State, Controlword
# (state, command) -> next state of the device control state machine (CiA 402 transition numbers); any
# other command leaves the state as it is
_TRANSITIONS: dict[tuple[Cia402State, Controlword], Cia402State] = {
    (_S.SWITCH_ON_DISABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 2
    (_S.READY_TO_SWITCH_ON, _C.SWITCH_ON): _S.SWITCHED_ON,  # 3
    (_S.READY_TO_SWITCH_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 3 + 4 (allowed by CiA 402)
    (_S.READY_TO_SWITCH_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 7
    (_S.READY_TO_SWITCH_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 7
    (_S.SWITCHED_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 4
    (_S.SWITCHED_ON, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 6
    (_S.SWITCHED_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 10
    (_S.SWITCHED_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 10
    (_S.OPERATION_ENABLED, _C.DISABLE_OPERATION): _S.SWITCHED_ON,  # 5
    (_S.OPERATION_ENABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 8
    (_S.OPERATION_ENABLED, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 9
    (_S.OPERATION_ENABLED, _C.QUICK_STOP): _S.QUICK_STOP_ACTIVE,  # 11
    (_S.QUICK_STOP_ACTIVE, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 12
    (_S.QUICK_STOP_ACTIVE, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 16 (quick stop option codes 5-8)
}


@dataclass
class Cia402StateMachine:
    """The CiA 402 power drive system automaton of one drive.

    ``state`` starts in NOT READY TO SWITCH ON; :meth:`power_up` performs transitions 0-1 (self test done)
    to SWITCH ON DISABLED. :meth:`apply_controlword` performs the transitions a master commands;
    :meth:`raise_fault` the fault transitions 13-14 (the fault reaction is immediate here: the power stage
    is switched off at once and the drive lands in FAULT). ``error_code`` holds the CiA 301 emergency code of
    the last fault (0 when none).
    """

    state: Cia402State = Cia402State.NOT_READY_TO_SWITCH_ON
    error_code: int = 0
    last_controlword: int = 0

    def power_up(self) -> None:
        """Transitions 0 and 1: initialisation finished, go to SWITCH ON DISABLED."""
        if self.state is Cia402State.NOT_READY_TO_SWITCH_ON:
            self.state = Cia402State.SWITCH_ON_DISABLED

    def reset(self) -> None:
        """Back to power-on (NMT reset node): NOT READY TO SWITCH ON, no fault, then transition 1."""
        self.state = Cia402State.NOT_READY_TO_SWITCH_ON
        self.error_code = 0
        self.last_controlword = 0
        self.power_up()

    @property
    def operation_enabled(self) -> bool:
        """True in OPERATION ENABLED: the only state where the drive produces commanded torque / motion."""
        return self.state is Cia402State.OPERATION_ENABLED

    @property
    def powered(self) -> bool:
        """True while the power stage is on (voltage enabled)."""
        return self.state in _POWERED

    def statusword(self, target_reached: bool = False, internal_limit: bool = False) -> int:
        """The statusword (0x6041): state coding plus voltage enabled, remote, target reached, limit."""
        word = STATUSWORD_OF_STATE[self.state] | Statusword.REMOTE
        if self.powered:
            word |= Statusword.VOLTAGE_ENABLED
        if target_reached:
            word |= Statusword.TARGET_REACHED
        if internal_limit:
            word |= Statusword.INTERNAL_LIMIT
        return word

    def raise_fault(self, error_code: int) -> None:
        """Transitions 13 and 14: a fault switches the power stage off and the drive ends in FAULT."""
        if self.state is not Cia402State.FAULT:
            self.error_code = error_code
        self.state = Cia402State.FAULT

    def apply_controlword(self, controlword: int) -> Cia402State:
        """Apply one received controlword (0x6040) and return the new state (CiA 402 transition numbers)."""
        controlword &= 0xFFFF
        cmd = decode_controlword(controlword, self.last_controlword)
        self.last_controlword = controlword
        s = self.state
        S, C = Cia402State, Controlword
        if s is S.FAULT:
            if cmd is C.FAULT_RESET:  # 15
                self.state = S.SWITCH_ON_DISABLED
                self.error_code = 0
            return self.state
        self.state = _TRANSITIONS.get((s, cmd), s)  # None, FAULT_RESET and the rest: no transition
        return self.state


@dataclass
class NmtStateMachine:
    """CiA 301 NMT slave state of one node. PDOs are exchanged only in OPERATIONAL."""

    node_id: int
    state: NmtState = NmtState.PRE_OPERATIONAL
    boot_pending: bool = True  # a boot-up heartbeat (state byte 0x00) is due

    def apply(self, command: int, target_node: int) -> bool:
        """Apply an NMT frame (command specifier, node id; 0 addresses all nodes).

        Returns True when a reset happened (the caller resets the application / communication and the node
        sends a boot-up message). Raises ValueError for an unknown command specifier.
        """
        if target_node not in (0, self.node_id):
            return False
        try:
            cmd = NmtCommand(command)
        except ValueError:
            raise ValueError(f"unknown NMT command specifier 0x{command:02X}") from None
        if cmd is NmtCommand.START:
            self.state = NmtState.OPERATIONAL
        elif cmd is NmtCommand.STOP:
            self.state = NmtState.STOPPED
        elif cmd is NmtCommand.ENTER_PRE_OPERATIONAL:
            self.state = NmtState.PRE_OPERATIONAL
        else:  # reset node / reset communication: initialisation, boot-up message, pre-operational
            self.state = NmtState.PRE_OPERATIONAL
            self.boot_pending = True
            return True
        return False

    @property
    def pdo_enabled(self) -> bool:
        """True when the node may receive and transmit PDOs (NMT OPERATIONAL)."""
        return self.state is NmtState.OPERATIONAL


# States in which a drive's power stage is on and the RPDO watchdog (CiA 301 RPDO timeout) is armed
_WATCHDOG_STATES = frozenset(
    {Cia402State.SWITCHED_ON, Cia402State.OPERATION_ENABLED, Cia402State.QUICK_STOP_ACTIVE}
)


class SyncRpdoNode:
    """Communication side shared by the emulated wheel drives and cylinders (both are dataclasses with the
    fields ``node_id``, ``sm`` (:class:`Cia402StateMachine`), ``nmt``, ``emcy_queue``, ``_pending`` and
    ``_last_rx_s``).

    An RPDO is accepted only in NMT OPERATIONAL and buffered until the next SYNC (CiA 301 synchronous RPDO,
    transmission type 1); a node that is switched on and hears no RPDO for its timeout faults.
    """

    node_id: int
    sm: Cia402StateMachine
    nmt: NmtStateMachine
    emcy_queue: list[int]
    _pending: tuple[int, float] | None
    _last_rx_s: float | None

    def __post_init__(self) -> None:
        self.nmt = NmtStateMachine(self.node_id)
        self.sm.power_up()

    def _buffer_rpdo(self, controlword: int, value: float, now_s: float) -> bool:
        """Buffer (controlword, SI set-point) received at ``now_s``; False (ignored) unless operational."""
        if not self.nmt.pdo_enabled:
            return False
        self._pending = (int(controlword), float(value))
        self._last_rx_s = now_s
        return True

    def _apply_pending(self) -> float | None:
        """At a SYNC: the buffered RPDO's controlword goes to the state machine (an EMCY "no error" is
        queued when that clears a fault); returns its set-point, or None when no RPDO was buffered."""
        if self._pending is None:
            return None
        controlword, value = self._pending
        self._pending = None
        was_fault = self.sm.state is Cia402State.FAULT
        self.sm.apply_controlword(controlword)
        if was_fault and self.sm.state is not Cia402State.FAULT:
            self.emcy_queue.append(EmcyCode.NO_ERROR)
        return value

    def _rpdo_timed_out(self, now_s: float, timeout_s: float) -> bool:
        """True when the watchdog is armed (an RPDO came, the node is switched on, not faulted) and the last
        RPDO is older than ``timeout_s`` at ``now_s``."""
        if self._last_rx_s is None or self.sm.state not in _WATCHDOG_STATES:
            return False
        return now_s - self._last_rx_s > timeout_s + 1e-9
