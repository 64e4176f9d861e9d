"""The demo's plant side: the plant emulator, the perception stand-in and scripted faults (for fault tests).

Used in one process (embedded demo: ``DirectBuses`` on python-can ``virtual``, pumped by the gateway) and
as a separate process (``python -m hil_gateway.hil.plant_side``, for ``--bus socketcan``).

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
``restore``            undo ins_stop / drive_silent / perception_garbage (the cause goes away)
=====================  ==================================================================================
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil_gateway.can.cia402 import EmcyCode, tpdo_id
from hil_gateway.can.codec import Codec
from hil_gateway.can.config import CanConfig

FAULT_KINDS = (
    "ins_stop",
    "drive_silent",
    "drive_fault",
    "bad_crc",
    "perception_garbage",
    "perception_gone",
    "restore",
)


@dataclass(frozen=True)
class Fault:
    """One scripted fault at plant time ``t_s`` (see the module docstring)."""

    t_s: float
    kind: str
    arg: int = 0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; known: {FAULT_KINDS}")


class DirectBuses:
    """The emulator's BusPort on python-can buses without Notifier threads (deterministic in-process pump).

    Every frame it receives or sends is also given to ``recorder`` (the demo's CAN trace), and every frame
    it sends passes ``drop`` first (scripted faults drop frames at the transmitter).
    """

    def __init__(self, cfg: CanConfig, recorder: can.Listener | None = None) -> None:
        self.cfg = cfg
        self.recorder = recorder
        self.drop_ids: set[int] = set()
        self.drop_extended = False
        self._buses: dict[tuple[str, str], can.BusABC] = {}
        self._name: dict[tuple[str, str], str] = {}
        self._alias: dict[str, tuple[str, str]] = {}
        for name, b in cfg.buses.items():
            key = b.physical_key
            self._alias[name] = key
            if key not in self._buses:
                self._buses[key] = can.Bus(interface=b.interface, channel=b.channel, **b.kwargs)
                self._name[key] = name
        self.dropped = 0

    def _record(self, msg: can.Message, bus: str) -> None:
        if self.recorder is not None:
            msg.channel = bus
            self.recorder.on_message_received(msg)

    def send(self, name: str, msgs: can.Message | list[can.Message]) -> int:
        bus = self._buses[self._alias[name]]
        n = 0
        for m in msgs if isinstance(msgs, list) else [msgs]:
            if (m.is_extended_id and self.drop_extended) or (
                not m.is_extended_id and m.arbitration_id in self.drop_ids
            ):
                self.dropped += 1
                continue
            m.timestamp = time.time()
            bus.send(m)
            self._record(m, self._name[self._alias[name]])
            n += 1
        return n

    def recv(self, timeout_s: float | None = 0.0) -> tuple[str, can.Message] | None:
        if len(self._buses) == 1:  # one wire: block in the bus itself (releases the GIL while waiting)
            ((key, bus),) = self._buses.items()
            msg = bus.recv(timeout=timeout_s or 0.0)
            if msg is None:
                return None
            self._record(msg, self._name[key])
            return self._name[key], msg
        end = time.perf_counter() + (timeout_s or 0.0)
        while True:
            for key, bus in self._buses.items():
                msg = bus.recv(timeout=0.0)
                if msg is not None:
                    self._record(msg, self._name[key])
                    return self._name[key], msg
            if time.perf_counter() >= end:
                return None
            time.sleep(0.0002)

    def shutdown(self) -> None:
        for b in self._buses.values():
            b.shutdown()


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
    # the plant's true trajectory, one row per control period: (t_s, arc length m, speed m/s, max |slip|)
    true_log: list[tuple[float, float, float, float]] = field(default_factory=list)


class PlantSide:
    """Emulator + perception stand-in + fault script, stepped by the emulator's per-period hook."""

    STOP_SPEED_MPS = 0.05

    def __init__(
        self,
        can_cfg: CanConfig,
        scenario: Any,
        buses: Any,
        emulator_config: Any,
        perception: Any | None,
        faults: list[Fault] | None = None,
        direct: DirectBuses | None = None,
    ) -> None:
        from hil_gateway.model.params import load_robot_params
        from plant_emulator.emulator import Emulator

        self.can_cfg = can_cfg
        self.codec = Codec(can_cfg)
        self.direct = direct
        self.perception = perception
        self.faults = sorted(faults or [], key=lambda f: f.t_s)
        self.report = PlantReport()
        self._next_fault = 0
        self._last_speed_log = -1.0
        self.emulator = Emulator(
            can_cfg, load_robot_params(), scenario, buses, emulator_config, on_period=self._on_period
        )

    def _on_period(self, emu: Any) -> None:
        t = emu.t_s
        x = emu.physics.state
        while self._next_fault < len(self.faults) and self.faults[self._next_fault].t_s <= t + 1e-9:
            self._apply(self.faults[self._next_fault], emu)
            self._next_fault += 1
        if self.perception is not None:
            self.perception.step(t, float(x[0]), float(x[1]), float(x[2]))
        speed = float(np.hypot(x[3], x[4]))
        ph = emu.physics
        self.report.true_log.append((float(t), float(ph.s_m), speed, float(ph.take_window_slip())))
        if self.report.stopped_after_fault_s and self.report.stopped_after_fault_s[-1] is None:
            if speed < self.STOP_SPEED_MPS:
                self.report.stopped_after_fault_s[-1] = t
        if t - self._last_speed_log >= 0.1 - 1e-9:
            self._last_speed_log = t
            self.report.speed_log.append((round(t, 4), round(speed, 4)))

    def _apply(self, f: Fault, emu: Any) -> None:
        self.report.faults_applied.append((emu.t_s, f.kind, f.arg))
        if f.kind != "restore":
            self.report.stopped_after_fault_s.append(None)
        d = self.direct
        if f.kind == "ins_stop" and d is not None:
            d.drop_extended = True
        elif f.kind == "drive_silent" and d is not None:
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
        elif f.kind == "restore":
            if d is not None:
                d.drop_extended = False
                d.drop_ids.clear()
            if self.perception is not None:
                self.perception.core.garbage = False

    def finish(self) -> PlantReport:
        ph = self.emulator.physics
        r = self.report
        r.collisions = int(ph.collisions)
        r.max_abs_slip = float(ph.max_abs_slip)
        r.final_state = [float(v) for v in ph.state]
        r.final_t_s = float(self.emulator.t_s)
        r.emulator_stats = dict(self.emulator.stats)
        if self.perception is not None:
            r.perception_published = int(self.perception.core.published)
        return r


def parse_faults(text: str | None) -> list[Fault]:
    """Faults from JSON: ``[{"t_s": 5, "kind": "ins_stop"}, {"t_s": 9, "kind": "drive_fault", "arg": 2}]``."""
    if not text:
        return []
    return [Fault(float(f["t_s"]), str(f["kind"]), int(f.get("arg", 0))) for f in json.loads(text)]


def main(argv: list[str] | None = None) -> int:
    """Separate-process plant side for ``hil-gateway demo --bus socketcan``; ends on SIGTERM/SIGINT."""
    from hil_gateway.can.config import load_can_config
    from hil_gateway.hil.perception_standin import (
        PerceptionStandIn,
        PerceptionStandInConfig,
        ZenohPerceptionStandIn,
    )
    from hil_gateway.perception.zenoh_link import load_config
    from hil_gateway.service.buses import with_interface
    from hil_gateway.world.scenario import load_scenario
    from plant_emulator.emulator import EmulatorConfig

    ap = argparse.ArgumentParser(prog="python -m hil_gateway.hil.plant_side")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--bus", default="socketcan")
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--clock", default="lockstep")
    ap.add_argument(
        "--zenoh-connect", default=None, help="tcp/127.0.0.1:PORT of the gateway (no zenoh if absent)"
    )
    ap.add_argument("--perception-latency-s", type=float, default=0.1)
    ap.add_argument("--perception-range-m", type=float, default=None)
    ap.add_argument("--faults", default=None, help="JSON list of faults")
    ap.add_argument("--report", type=Path, required=True)
    ap.add_argument("--ready-file", type=Path, default=None, help="touched once the plant listens")
    a = ap.parse_args(argv)

    import zenoh

    can_cfg = with_interface(load_can_config(), a.bus, a.channel)
    scenario = load_scenario(a.scenario)
    direct = DirectBuses(can_cfg)
    session = None
    perception = None
    if a.zenoh_connect:
        session = zenoh.open(load_config(listen=[], connect=[a.zenoh_connect]))
        cfg = PerceptionStandInConfig(
            latency_s=a.perception_latency_s, detection_range_m=a.perception_range_m
        )
        offset = time.time() if a.clock == "realtime" else 0.0
        perception = ZenohPerceptionStandIn(
            session, lambda pub: PerceptionStandIn(scenario, cfg, pub, offset)
        )
    side = PlantSide(
        can_cfg, scenario, direct, EmulatorConfig(clock=a.clock), perception, parse_faults(a.faults), direct
    )
    stop = {"flag": False}

    def on_signal(signum: int, frame: Any) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    side.emulator.start()
    if a.ready_file:
        a.ready_file.write_text("ready\n")
    try:
        side.emulator.run(should_stop=lambda: stop["flag"])
    finally:
        rep = side.finish()
        a.report.write_text(json.dumps(asdict(rep)))
        if perception is not None:
            perception.close()
        if session is not None:
            session.close()
        direct.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
