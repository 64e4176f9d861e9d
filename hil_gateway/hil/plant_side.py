"""The demo's plant side: the plant emulator, the perception stand-in and scripted faults (for fault tests).

Used in one process (embedded demo: ``DirectBuses`` on python-can ``virtual``, pumped by the gateway) and
as a separate process (``python -m hil_gateway.commands.plant_side``, for ``--bus socketcan``).

A fault script is a list of ``Fault(t_s, kind, arg)`` applied at plant time ``t_s``:

=====================  ==================================================================================
kind                   effect
=====================  ==================================================================================
``ins_stop``           the INS stops transmitting (its frames are dropped at the plant's transmitter)
``drive_silent``       drive ``arg`` (wheel 1..4) stops answering: its TPDOs are dropped
``drive_fault``        drive ``arg`` goes to FAULT (CiA 402), torque drops to zero, as a real drive fault
``bad_crc``            a GATEWAY_STATUS frame with a corrupted CRC is put on the bus
``perception_garbage`` the perception stand-in publishes garbage instead of schema-v1 events
``perception_gone``    the perception stand-in stops and withdraws its liveliness token
``ins_jump``           the INS position jumps ``arg`` m north (default 100) and stays off until restore
``ins_bad_status``     the INS reports INS status ``arg`` (default 1: INS_ALIGNING) and no RTK position
``drive_spoof``        a second producer sends drive ``arg``'s TPDO1 (statusword OPERATION ENABLED)
                       every period, next to the real one
``cylinder_fault``     cylinder ``arg`` (10 * leg + cylinder, e.g. 23) goes to FAULT
``nmt_stop``           a foreign NMT master stops node ``arg`` (its PDOs stop; the gateway sees the frame)
``link_down``          the bus is lost for the plant: nothing it sends arrives, nothing but SYNC (the
                       lockstep clock) reaches it: the drives' RPDO watchdogs trip (bus-off)
``bus_flood``          ``arg`` (default 200) random classic frames per period on the drive bus
``restore``            undo ins_stop / drive_silent / perception_garbage / perception_gone / ins_jump /
                       ins_bad_status / drive_spoof / link_down / bus_flood (the cause goes away)
=====================  ==================================================================================
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from hil_gateway.can.buses import CanBuses
from hil_gateway.can.cia402 import COB_SYNC, STATUSWORD_OF_STATE, Cia402State, EmcyCode, tpdo_id
from hil_gateway.can.codec import Codec
from hil_gateway.can.config import CanConfig
from hil_gateway.model.params import load_robot_params
from plant_emulator.config import EmulatorConfig
from plant_emulator.emulator import Emulator

FAULT_KINDS = (
    "ins_stop",
    "drive_silent",
    "drive_fault",
    "bad_crc",
    "perception_garbage",
    "perception_gone",
    "ins_jump",
    "ins_bad_status",
    "drive_spoof",
    "cylinder_fault",
    "nmt_stop",
    "link_down",
    "bus_flood",
    "restore",
)
METRES_PER_DEG_LAT = 111_320.0  # ins_jump: north offset -> latitude, m per degree (close enough)


@dataclass(frozen=True)
class Fault:
    """One scripted fault at plant time ``t_s`` (see the module docstring)."""

    t_s: float
    kind: str
    arg: int = 0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; known: {FAULT_KINDS}")


class DirectBuses(CanBuses):
    """The plant side's ``BusSet``: every configured bus, read without Notifier threads (deterministic
    in-process pump), every frame recorded, scripted drops at the transmitter.

    Every frame it receives or sends is also given to ``recorder`` (the demo's CAN trace), and every frame
    it sends passes the drops first (``drop_ids``: 11-bit ids; ``drop_extended``: every 29-bit frame).
    """

    def __init__(self, cfg: CanConfig, recorder: can.Listener | None = None) -> None:
        super().__init__(cfg, names=list(cfg.buses), threads=False)
        self.recorder = recorder
        self.drop_ids: set[int] = set()
        self.drop_extended = False
        self.link_down = False  # nothing sent arrives, nothing but SYNC is received
        self.dropped = 0

    def _record(self, msg: can.Message, bus: str) -> None:
        if self.recorder is not None:
            msg.channel = bus
            self.recorder.on_message_received(msg)

    def send(self, bus_name: str, msgs: can.Message | Iterable[can.Message]) -> int:
        wire = self.wire_name(bus_name)
        kept = []
        # the recorder's stamp: one clock read per batch, none without a recorder (the receivers stamp
        # what they get; a clock read is a system call in User-Mode Linux)
        stamp = time.time() if self.recorder is not None else 0.0
        for m in [msgs] if isinstance(msgs, can.Message) else list(msgs):
            if (
                self.link_down
                or (m.is_extended_id and self.drop_extended)
                or (not m.is_extended_id and m.arbitration_id in self.drop_ids)
            ):
                self.dropped += 1
                continue
            m.timestamp = stamp
            kept.append(m)
        n = super().send(bus_name, kept) if kept else 0
        for m in kept[:n]:  # recorded: the first n (a failed send, rare: a bus shut down or a full queue)
            self._record(m, wire)
        return n

    def recv(self, timeout_s: float | None = 0.0) -> tuple[str, can.Message] | None:
        item = super().recv(timeout_s)
        while item is not None and self.link_down and item[1].arbitration_id != COB_SYNC:
            self.dropped += 1
            item = super().recv(0.0)
        if item is not None:
            self._record(item[1], item[0])
        return item


@dataclass
class PlantReport:
    """What the plant side saw (for metrics.json and the fault tests)."""

    collisions: int = 0
    max_abs_slip: float = 0.0
    final_state: list[float] = field(default_factory=list)
    final_t_s: float = 0.0
    faults_applied: list[tuple[float, str, int]] = field(default_factory=list)
    # plant time, s, at which the robot was first seen stopped (|v| < stop_speed_mps) after each fault
    stopped_after_fault_s: list[float | None] = field(default_factory=list)
    perception_published: int = 0
    emulator_stats: dict = field(default_factory=dict)
    speed_log: list[tuple[float, float]] = field(default_factory=list)  # (t_s, speed m/s) every 0.1 s
    plant: dict = field(default_factory=dict)  # the plant profile and seed (metrics.json "plant")
    # the plant's true trajectory, one row per control period: (t_s, arc length m, speed m/s, max |slip|)
    true_log: list[tuple[float, float, float, float]] = field(default_factory=list)
    # the plant side's CPU time since it was built, s (its process, or its thread in the embedded
    # realtime demo; lockstep: the pump's share of the one thread), and its buses' system calls / frames
    cpu_s: float = 0.0
    bus_io: dict = field(default_factory=dict)


class PlantSide:
    """Emulator + perception stand-in + fault script, stepped by the emulator's per-period hook."""

    STOP_SPEED_MPS = 0.05

    def __init__(
        self,
        can_cfg: CanConfig,
        scenario: Any,
        buses: DirectBuses,
        emulator_config: EmulatorConfig,
        perception: Any | None,
        faults: list[Fault] | None = None,
        plant: Any | None = None,
        seed: int | None = None,
    ) -> None:
        """``buses``: the emulator's buses, also where the scripted drops act; ``perception``: the
        perception stand-in stepped every control period (None: no perception)."""
        self.can_cfg = can_cfg
        self.codec = Codec(can_cfg)
        self.buses = buses
        self.perception = perception
        self.faults = sorted(faults or [], key=lambda f: f.t_s)
        self.report = PlantReport()
        self._next_fault = 0
        self._last_speed_log = -1.0
        self._ins_jump_m = 0.0
        self._ins_status: int | None = None
        self._spoof_drive: int | None = None
        self._flood = 0
        self._rng = np.random.default_rng(seed or 0)
        self.emulator = Emulator(
            can_cfg,
            load_robot_params(),
            scenario,
            buses,
            emulator_config,
            on_period=self._on_period,
            plant=plant,
            seed=seed,
        )
        self.report.plant = self.emulator.models.summary()
        measure = self.emulator.ins.measure

        def ins_measure(*args: Any, **kw: Any) -> list:  # the INS faults act on what the INS reports
            return [(name, self._ins_fault(sol)) for name, sol in measure(*args, **kw)]

        self.emulator.ins.measure = ins_measure  # type: ignore[method-assign]

    def _ins_fault(self, sol: Any) -> Any:
        if self._ins_jump_m:
            sol = dataclasses.replace(sol, lat_deg=sol.lat_deg + self._ins_jump_m / METRES_PER_DEG_LAT)
        if self._ins_status is not None:
            sol = dataclasses.replace(sol, ins_status=self._ins_status, position_type=0)
        return sol

    def inject(self, kind: str, arg: int = 0) -> None:
        """Apply a fault now (plant time), outside the script."""
        self._apply(Fault(self.emulator.t_s, kind, arg), self.emulator)

    def _on_period(self, emu: Any) -> None:
        t = emu.t_s
        x = emu.physics.state
        self._attack(emu)
        while self._next_fault < len(self.faults) and self.faults[self._next_fault].t_s <= t + 1e-9:
            self._apply(self.faults[self._next_fault], emu)
            self._next_fault += 1
        if self.perception is not None:
            # realtime: stamps in Unix time, from the plant clock's origin as it is now (the plant starts
            # after the stand-in and may skip time when it falls behind; a stamp fixed at set-up went
            # stale): RealtimeClock.unix_offset_s, which follows every skip
            offset = emu.clock.unix_offset_s(t) if emu.clock.mode == "realtime" else None
            self.perception.step(t, float(x[0]), float(x[1]), float(x[2]), offset)
        speed = float(np.hypot(x[3], x[4]))
        ph = emu.physics
        self.report.true_log.append((float(t), float(ph.s_m), speed, float(ph.take_window_slip())))
        if self.report.stopped_after_fault_s and self.report.stopped_after_fault_s[-1] is None:
            if speed < self.STOP_SPEED_MPS:
                self.report.stopped_after_fault_s[-1] = t
        if t - self._last_speed_log >= 0.1 - 1e-9:
            self._last_speed_log = t
            self.report.speed_log.append((round(t, 4), round(speed, 4)))

    def _attack(self, emu: Any) -> None:
        """This period's frames of the active spoofer / flood (they reach the gateway, not the plant)."""
        bus = self.can_cfg.drives.bus
        if self._spoof_drive is not None:
            sw = STATUSWORD_OF_STATE[Cia402State.OPERATION_ENABLED]
            node = self.codec.drive_node(self._spoof_drive)
            self.buses.send(bus, self.codec.encode_drive_status(node, sw, 0.0))
        if self._flood:
            ids = self._rng.integers(0, 0x800, self._flood)
            lens = self._rng.integers(0, 9, self._flood)
            for cob, n in zip(ids, lens, strict=True):
                data = self._rng.integers(0, 256, int(n), dtype=np.uint8).tobytes()
                self.buses.send(bus, can.Message(arbitration_id=int(cob), data=data, is_extended_id=False))

    def _apply(self, f: Fault, emu: Any) -> None:
        self.report.faults_applied.append((emu.t_s, f.kind, f.arg))
        if f.kind != "restore":
            self.report.stopped_after_fault_s.append(None)
        d = self.buses
        if f.kind == "ins_stop":
            d.drop_extended = True
        elif f.kind == "drive_silent":
            node = self.codec.drive_node(f.arg)
            d.drop_ids |= {tpdo_id(node, 1), tpdo_id(node, 2)}
        elif f.kind == "drive_fault":
            emu.drives[f.arg - 1].fault(EmcyCode.CONTINUOUS_OVER_CURRENT)
        elif f.kind == "bad_crc":
            good = self.codec.encode_gateway_status("running", 0, "track")
            bad = can.Message(
                arbitration_id=good.arbitration_id,
                data=bytes([good.data[0] ^ 0x5A]) + bytes(good.data[1:]),
                is_extended_id=False,
            )
            emu.buses.send(self.can_cfg.gateway.bus, bad)
        elif f.kind == "perception_garbage" and self.perception is not None:
            self.perception.core.garbage = True
        elif f.kind == "perception_gone" and self.perception is not None:
            self.perception.go_silent()
        elif f.kind == "ins_jump":
            self._ins_jump_m = float(f.arg or 100)
        elif f.kind == "ins_bad_status":
            self._ins_status = int(f.arg or 1)
        elif f.kind == "drive_spoof":
            self._spoof_drive = f.arg or 1
        elif f.kind == "cylinder_fault":
            leg, cyl = divmod(f.arg or 11, 10)
            c = emu.cylinders[leg - 1][cyl - 1]
            c.fault(
                EmcyCode.CONTINUOUS_OVER_CURRENT, float(emu.physics.cylinder_positions_m[leg - 1, cyl - 1])
            )
        elif f.kind == "nmt_stop":
            node = f.arg or self.codec.drive_node(1)
            msg = self.codec.encode_nmt("stop", node)
            self.buses.send(self.can_cfg.drives.bus, msg)  # the gateway sees the foreign master's frame
            emu.handle(self.can_cfg.drives.bus, msg)  # and so do the plant's nodes
        elif f.kind == "link_down":
            d.link_down = True
        elif f.kind == "bus_flood":
            self._flood = f.arg or 200
        elif f.kind == "restore":
            d.drop_extended = False
            d.drop_ids.clear()
            d.link_down = False
            self._ins_jump_m, self._ins_status, self._spoof_drive, self._flood = 0.0, None, None, 0
            if self.perception is not None:
                self.perception.core.garbage = False
                come_back = getattr(self.perception, "come_back", None)
                if come_back is not None:
                    come_back()

    def finish(self) -> PlantReport:
        ph = self.emulator.physics
        r = self.report
        r.collisions = int(ph.collisions)
        r.max_abs_slip = float(ph.max_abs_slip)
        r.final_state = [float(v) for v in ph.state]
        r.final_t_s = float(self.emulator.t_s)
        r.emulator_stats = dict(self.emulator.stats)
        r.bus_io = getattr(self.buses, "io_stats", dict)()
        if self.perception is not None:
            r.perception_published = int(self.perception.core.published)
        return r


def parse_faults(text: str | None) -> list[Fault]:
    """Faults from JSON: ``[{"t_s": 5, "kind": "ins_stop"}, {"t_s": 9, "kind": "drive_fault", "arg": 2}]``."""
    if not text:
        return []
    return [Fault(float(f["t_s"]), str(f["kind"]), int(f.get("arg", 0))) for f in json.loads(text)]
