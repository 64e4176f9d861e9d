"""CiA 402 / CANopen NMT master side: bring every node to OPERATION ENABLED, reset faults, disable.

The protocol (states, statusword decoding, controlword values, NMT states) is ``hil_gateway.can.cia402``;
this module only decides. Per CiA 402 (IEC 61800-7-201) "device control" the enable path is shutdown,
switch on, enable operation (one step per cycle as the statusword confirms), disable is "disable
operation" then shutdown, and a fault is reset by a rising edge of controlword bit 7. In cyclic synchronous
modes the controlword travels in the node's RPDO, so the master only decides, per cycle, which controlword
each node's RPDO carries. NMT (CiA 301): "start remote node" (broadcast) until every heartbeat reports
OPERATIONAL.

Within one period (from one controlword decision of a node to the next) the master keeps the worst state
any statusword of that node reported (FAULT over not enabled over OPERATION ENABLED): a second producer of
the node's TPDO (a spoofer, or a late frame) cannot mask a FAULT the real node reported in the same cycle.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from hil_gateway.can.cia402 import FAULT_STATES, Cia402State, Controlword, NmtState, state_from_statusword

# Controlword that moves a node one step towards OPERATION ENABLED, per state (CiA 402 transitions 2, 3, 4;
# QUICK STOP ACTIVE goes to SWITCH ON DISABLED first, transition 12). Other states: disable voltage.
_ENABLE_STEP: dict[Cia402State, Controlword] = {
    Cia402State.SWITCH_ON_DISABLED: Controlword.SHUTDOWN,
    Cia402State.READY_TO_SWITCH_ON: Controlword.SWITCH_ON,
    Cia402State.SWITCHED_ON: Controlword.ENABLE_OPERATION,
    Cia402State.OPERATION_ENABLED: Controlword.ENABLE_OPERATION,
    Cia402State.QUICK_STOP_ACTIVE: Controlword.DISABLE_VOLTAGE,
}


@dataclass
class NodeTrack:
    """What the master knows about one node."""

    name: str
    node_id: int
    statusword: int | None = None
    nmt_state: int | None = None
    fault_reset_phase: int = 0  # 0 idle, 1 sending bit7 low, 2 sending bit7 high
    period_rank: int | None = None  # rank (state_rank) of the worst statusword since the last decision

    @property
    def state(self) -> Cia402State:
        return state_from_statusword(self.statusword)


def state_rank(state: Cia402State) -> int:
    """How bad a reported state is: 2 faulted, 1 not enabled (or unknown), 0 OPERATION ENABLED."""
    if state in FAULT_STATES:
        return 2
    return 0 if state is Cia402State.OPERATION_ENABLED else 1


@dataclass
class Cia402Master:
    """Per-cycle controlword decisions for every drive and cylinder, and NMT start requests.

    Attributes:
        nmt_retry_s: NMT start is re-sent at most this often while a node is not operational, s.
        masked: node -> statuswords ignored because a worse one of the same period was kept.
    """

    nodes: dict[str, NodeTrack] = field(default_factory=dict)
    nmt_retry_s: float = 0.5
    want_enabled: bool = True
    masked: Counter = field(default_factory=Counter)
    _last_nmt_s: float | None = None

    @classmethod
    def for_nodes(cls, nodes: Iterable[tuple[str, int]], nmt_retry_s: float = 0.5) -> Cia402Master:
        """Master for the given (name, node_id) pairs."""
        return cls({n: NodeTrack(n, i) for n, i in nodes}, nmt_retry_s=nmt_retry_s)

    @classmethod
    def for_robot(cls, codec: Any) -> Cia402Master:
        """Master for the robot's 28 nodes: drive1..4 and leg<g>.cyl<c>, node ids from ``codec``."""
        nodes = [(f"drive{w}", codec.drive_node(w)) for w in range(1, 5)]
        nodes += [(f"leg{g}.cyl{c}", codec.cylinder_node(g, c)) for g in range(1, 5) for c in range(1, 7)]
        return cls.for_nodes(nodes)

    def on_statusword(self, name: str, statusword: int) -> None:
        """A statusword of node ``name``; within one period the worst one reported is kept (module doc)."""
        n = self.nodes[name]
        rank = state_rank(state_from_statusword(int(statusword)))
        if n.period_rank is not None and rank < n.period_rank:
            self.masked[name] += 1
            return
        n.statusword = int(statusword)
        n.period_rank = rank

    def on_heartbeat(self, name: str, nmt_state: int) -> None:
        self.nodes[name].nmt_state = int(nmt_state)

    def nmt_start_due(self, now_s: float) -> bool:
        """True when an NMT 'start remote node' (broadcast) should be sent this cycle."""
        if not self.want_enabled:
            return False
        pending = any(n.nmt_state != NmtState.OPERATIONAL for n in self.nodes.values())
        if pending and (self._last_nmt_s is None or now_s - self._last_nmt_s >= self.nmt_retry_s):
            self._last_nmt_s = now_s
            return True
        return False

    def request_fault_reset(self) -> None:
        """Reset every faulted node (a rising edge of controlword bit 7) on the next cycles."""
        for n in self.nodes.values():
            if n.state in FAULT_STATES and n.fault_reset_phase == 0:
                n.fault_reset_phase = 1

    def controlword(self, name: str) -> int:
        """The controlword node ``name``'s RPDO carries this cycle (advances the fault-reset edge)."""
        n = self.nodes[name]
        st = n.state
        n.period_rank = None  # the decision of this period is taken: a new period of statuswords begins
        if n.fault_reset_phase == 1:  # bit 7 low first, so that the next cycle is a rising edge
            n.fault_reset_phase = 2
            return Controlword.DISABLE_VOLTAGE
        if n.fault_reset_phase == 2:
            n.fault_reset_phase = 0
            return Controlword.FAULT_RESET
        if not self.want_enabled:
            if st is Cia402State.OPERATION_ENABLED:
                return Controlword.DISABLE_OPERATION  # transition 5 -> SWITCHED ON
            if st is Cia402State.SWITCH_ON_DISABLED:
                return Controlword.DISABLE_VOLTAGE
            return Controlword.SHUTDOWN
        return _ENABLE_STEP.get(st, Controlword.DISABLE_VOLTAGE)

    @property
    def all_enabled(self) -> bool:
        return all(n.state is Cia402State.OPERATION_ENABLED for n in self.nodes.values())

    @property
    def all_disabled(self) -> bool:
        """No node is in OPERATION ENABLED (or SWITCHED ON) any more."""
        return all(
            n.state not in (Cia402State.OPERATION_ENABLED, Cia402State.SWITCHED_ON)
            for n in self.nodes.values()
        )

    @property
    def faulted(self) -> list[str]:
        return [n.name for n in self.nodes.values() if n.state in FAULT_STATES]

    def states(self) -> dict[str, str]:
        return {n.name: n.state.value for n in self.nodes.values()}
