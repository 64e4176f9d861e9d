"""A minimal CANopen master for bench checks and tests of the emulator: plain python-can + the codec.

It is deliberately not the gateway: no controller, no supervision, just "send this, SYNC, show me what
came back". It talks to the emulator over any buses (``CanBuses``), either a separate process on SocketCAN
or an in-process emulator on python-can ``virtual`` buses (then ``pump`` runs the emulator while waiting).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import can
import numpy as np

from hil_gateway.can.buses import BusSet
from hil_gateway.can.cia402 import STATE_MASK, STATUSWORD_OF_STATE, Cia402State, Controlword, NmtCommand
from hil_gateway.can.codec import Codec, Decoded
from hil_gateway.can.config import CanConfig
from hil_gateway.model.dynamics import make_plant_step, nominal_p
from hil_gateway.model.params import RobotParams

# CiA 402 power-up of a drive: (controlword sent, statusword & STATE_MASK expected after the next SYNC)
ENABLE_SEQUENCE: tuple[tuple[int, int], ...] = (
    (Controlword.SHUTDOWN, STATUSWORD_OF_STATE[Cia402State.READY_TO_SWITCH_ON]),
    (Controlword.SWITCH_ON, STATUSWORD_OF_STATE[Cia402State.SWITCHED_ON]),
    (Controlword.ENABLE_OPERATION, STATUSWORD_OF_STATE[Cia402State.OPERATION_ENABLED]),
)


@dataclass
class BenchClient:
    """Test master.

    Args:
        cfg: the same ``[can]`` configuration the emulator uses.
        buses: send/recv by bus name (a ``BusSet``, e.g. ``CanBuses``).
        pump: called while waiting for frames (in-process emulator: ``lambda: emu.poll(0.0)``).
    """

    cfg: CanConfig
    buses: BusSet
    pump: Callable[[], object] | None = None
    codec: Codec = field(init=False)
    received: list[Decoded] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.codec = Codec(self.cfg)

    # ---- sending --------------------------------------------------------------------------------
    def send(self, bus: str, msgs: can.Message | list[can.Message]) -> None:
        """Send frames on bus ``bus``."""
        self.buses.send(bus, msgs)

    def nmt(self, command: str | int, node: int = 0) -> None:
        """NMT command on every wire that carries actuators."""
        for bus in self.cfg.sync_buses():
            self.send(bus, self.codec.encode_nmt(command, node))

    def drive(self, wheel: int, controlword: int, torque_nm: float) -> None:
        """RPDO1 of the drive of wheel ``wheel`` (1..4)."""
        node = self.codec.drive_node(wheel)
        self.send(self.cfg.drives.bus, self.codec.encode_drive_command(node, controlword, torque_nm))

    def cylinder(self, leg: int, cyl: int, controlword: int, position_m: float) -> None:
        """RPDO1 of cylinder ``cyl`` of leg ``leg``."""
        node = self.codec.cylinder_node(leg, cyl)
        self.send(self.cfg.cylinders.bus, self.codec.encode_cylinder_command(node, controlword, position_m))

    def sync(self, expect: Iterable[str] = (), timeout_s: float = 5.0) -> dict[str, Decoded]:
        """SYNC on every actuator wire, then wait until a frame named in ``expect`` (DBC names, e.g.
        "DRIVE1_TPDO1") arrived for each; returns the newest frame per name received meanwhile."""
        for bus in self.cfg.sync_buses():
            self.send(bus, self.codec.encode_sync())
        return self.collect(expect, timeout_s)

    def enable_drives(self, torque_nm: float = 0.0) -> list[list[int]]:
        """NMT start, then each step of ``ENABLE_SEQUENCE`` to all four drives followed by a SYNC.

        Returns, per step, the four drives' statusword state bits (``& STATE_MASK``) that answered the
        SYNC; the caller checks them against ``ENABLE_SEQUENCE``.
        """
        self.nmt(NmtCommand.START)
        names = [f"DRIVE{i}_TPDO1" for i in range(1, 5)]
        states = []
        for controlword, _expected in ENABLE_SEQUENCE:
            for wheel in range(1, 5):
                self.drive(wheel, controlword, torque_nm)
            got = self.sync(names)
            states.append([got[n].signals["statusword"] & STATE_MASK for n in names])
        return states

    # ---- receiving ------------------------------------------------------------------------------
    def collect(self, expect: Iterable[str] = (), timeout_s: float = 1.0) -> dict[str, Decoded]:
        """Receive until every name in ``expect`` was seen (or ``timeout_s`` passed; with no ``expect``,
        until the bus stays quiet for 50 ms). Returns the newest frame per DBC name; all are appended to
        ``received``. Raises TimeoutError listing what is missing."""
        want = set(expect)
        got: dict[str, Decoded] = {}
        deadline = time.monotonic() + timeout_s
        quiet_since = time.monotonic()
        while True:
            item = self.buses.recv(0.0)
            if item is None:
                if self.pump is not None:
                    self.pump()
                item = self.buses.recv(0.001 if self.pump is not None else 0.005)
            if item is not None:
                d = self.codec.decode(item[1], item[0])
                quiet_since = time.monotonic()
                if d is not None:
                    got[d.frame] = d
                    self.received.append(d)
                    want.discard(d.frame)
                if expect and not want:
                    return got
                continue
            now = time.monotonic()
            if not expect and now - quiet_since > 0.05:
                return got
            if now > deadline:
                if want:
                    raise TimeoutError(f"no {sorted(want)} within {timeout_s} s")
                return got


def model_prediction(
    params: RobotParams,
    initial_state: Iterable[float],
    n_periods: int,
    torque_nm: float,
    idle_periods: int = 3,
    period_s: float = 0.02,
    dt_s: float = 1e-3,
    slew_nm_per_s: float = 1000.0,
    surface: str = "dry_asphalt",
) -> list[tuple[float, np.ndarray]]:
    """What the model itself predicts for a bench drive test from rest (the emulator's reference).

    The robot starts at ``initial_state`` with all speeds zeroed, stands ``idle_periods`` control periods
    at zero torque (while the drives are enabled), then all four motors are commanded ``torque_nm`` (N m),
    reached at ``slew_nm_per_s``; integrated with ``make_plant_step`` at ``dt_s`` (8 RK4 sub-steps), torque
    held per step. Per period: (wheel W1's mean speed over the period, rad/s, i.e. what an encoder's count
    difference reports; the state (10,) at the period's end).
    """
    step = make_plant_step(params, surface, dt_s, 8)
    x = np.asarray(list(initial_state), float).copy()
    x[3:] = 0.0
    p = nominal_p(params)
    per_period = round(period_s / dt_s)
    for _ in range(per_period * idle_periods):
        x = np.asarray(step(x, np.zeros(4), p)).ravel()
    out = []
    u = 0.0
    for _ in range(n_periods):
        angle = 0.0
        for _ in range(per_period):
            w_before = x[6]
            u = min(torque_nm, u + slew_nm_per_s * dt_s)
            x = np.asarray(step(x, np.full(4, u), p)).ravel()
            angle += 0.5 * (w_before + x[6]) * dt_s
        out.append((angle / (per_period * dt_s), x.copy()))
    return out
