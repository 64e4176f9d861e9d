"""The fault campaign of ``hil-gateway faults --out DIR``: every fault of the matrix, a resume after each.

Each fault runs in a short mission of its own (default: Test 1 on the ``ideal`` plant profile, lockstep,
the gateway and the emulator in one process over python-can ``virtual``, zenoh on loopback):

1. start, run until ``fault_at_s`` (gateway clock, s) at cruise speed;
2. inject the fault: on the plant side (``hil_gateway.hil.plant_side``: INS, drives, cylinders, NMT, bus),
   on zenoh (an attacker session: garbage, a flood, oversize payloads) or on the gateway (SIGTERM: the
   shut-down path, then a restart of the service as systemd would do it);
3. the cause goes away ``restore_after_s`` later (one-shot faults need no restore: the resume resets them);
4. from ``resume_after_s`` after the fault, an operator session sends ``{"command": "resume"}`` on zenoh
   (attachment ``{"sender": "operator.campaign"}``) every 0.5 s until the gateway runs again;
5. ``settle_s`` later the run ends.

Each row (``FaultRow``): ``fault``, ``detected`` (a safe stop, or for faults the gateway only counts, the
counter that moved), ``reaction_s`` (gateway time from the fault to the safe stop; SIGTERM: to the drives
disabled), ``recovered`` (running again after the resume and still running at the end),
``max_error_after_resume_m`` (largest |X|, |Y| error on the plant's true pose during the ``settle_s``
after the resume; yaw in ``max_yaw_error_after_resume_deg``), ``within_bounds`` (the paper's Test 1
bounds 0.042 m / 0.043 m / 1.78 deg) and ``lost`` (what the fault cost). ``write_report`` writes
DIR/faults.json and DIR/faults.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from hil_gateway.can.buses import with_interface
from hil_gateway.can.config import load_can_config
from hil_gateway.can.local_bus import LOCAL_INTERFACE
from hil_gateway.hil.demo import free_tcp_port, start_plant_process
from hil_gateway.hil.perception_standin import (
    PerceptionStandIn,
    PerceptionStandInConfig,
    ZenohPerceptionStandIn,
)
from hil_gateway.hil.plant_side import DirectBuses, Fault, PlantSide
from hil_gateway.perception.schema import encode_obstacle_event
from hil_gateway.perception.zenoh_link import KEY_COMMAND, KEY_OBSTACLES, load_config, sender_attachment
from hil_gateway.service.config import ServiceConfig, load_service_config
from hil_gateway.service.gateway import Gateway
from hil_gateway.service.record import CycleRecord
from hil_gateway.service.runner import open_service
from hil_gateway.service.scheduler import CycleTick, LockstepScheduler
from hil_gateway.service.supervisor import Mode
from hil_gateway.world.obstacles import ObstacleEvent
from hil_gateway.world.scenario import load_scenario
from plant_emulator.config import EmulatorConfig
from plant_emulator.profile import load_plant_profile

# the paper's Test 1 maximum tracking errors (X m, Y m, yaw deg), Sec. 5
TEST1_BOUNDS = (0.042, 0.043, 1.78)
OPERATOR = "operator.campaign"
ATTACKER = "attacker"


@dataclass(frozen=True)
class FaultSpec:
    """One row of the matrix.

    Attributes:
        name: the row's name.
        plant: (kind, arg) of a plant-side fault (``plant_side.Fault`` kinds), or None.
        zenoh: attacker action on zenoh: "garbage", "flood" or "oversize", or None.
        gateway: "sigterm" (shut-down, then a restart), or None.
        restore_after_s: the cause goes away this long after the fault, s (None: it stays until the
            resume resets it, e.g. a node fault).
        what: one line for the table.
    """

    name: str
    what: str
    plant: tuple[str, int] | None = None
    zenoh: str | None = None
    gateway: str | None = None
    restore_after_s: float | None = 1.0


MATRIX: tuple[FaultSpec, ...] = (
    FaultSpec("none", "no fault: the reference row (a resume is sent, and refused)", restore_after_s=None),
    FaultSpec("ins_stop", "the INS stops transmitting for 1 s", plant=("ins_stop", 0)),
    FaultSpec("ins_jump", "the INS position jumps 100 m north for 1 s", plant=("ins_jump", 100)),
    FaultSpec(
        "ins_bad_status", "the INS reports 'aligning', no RTK position, for 1 s", plant=("ins_bad_status", 1)
    ),
    FaultSpec("drive_silent", "drive 2 stops answering for 1 s", plant=("drive_silent", 2)),
    FaultSpec(
        "drive_fault", "drive 3 goes to FAULT (over-current)", plant=("drive_fault", 3), restore_after_s=None
    ),
    FaultSpec("drive_spoofed", "a second producer sends drive 1's TPDO1 for 1 s", plant=("drive_spoof", 1)),
    FaultSpec(
        "cylinder_fault",
        "cylinder 3 of leg 2 goes to FAULT",
        plant=("cylinder_fault", 23),
        restore_after_s=None,
    ),
    FaultSpec("nmt_stop", "a foreign NMT master stops drive 2", plant=("nmt_stop", 2), restore_after_s=None),
    FaultSpec(
        "bus_off", "bus-off: the plant's bus is lost for 0.5 s", plant=("link_down", 0), restore_after_s=0.5
    ),
    FaultSpec("bus_flood", "200 random frames per period for 1 s", plant=("bus_flood", 200)),
    FaultSpec("zenoh_garbage", "garbage on the obstacle key, 100 per s for 1 s", zenoh="garbage"),
    FaultSpec(
        "zenoh_flood",
        "10,000 obstacle events of one id per s, 1,000 bad commands per s, for 1 s",
        zenoh="flood",
    ),
    FaultSpec(
        "zenoh_oversize",
        "1 MB payloads on the obstacle and command keys, 250 per s for 1 s",
        zenoh="oversize",
    ),
    FaultSpec(
        "perception_gone", "perception withdraws its liveliness token for 1 s", plant=("perception_gone", 0)
    ),
    FaultSpec("gateway_sigterm", "SIGTERM to the gateway, then a restart of the service", gateway="sigterm"),
)
# rows of the two-process mode only (--bus socketcan): the emulator process stopped or killed
SOCKETCAN_ROWS: tuple[FaultSpec, ...] = (
    FaultSpec(
        "emulator_stop", "SIGSTOP to the emulator process for 1 s, then SIGCONT", plant=("emulator_stop", 0)
    ),
    FaultSpec(
        "emulator_kill", "SIGKILL to the emulator process, a new one 1 s later", plant=("emulator_kill", 0)
    ),
)
FAULT_NAMES = tuple(f.name for f in MATRIX)
EXTRA_SOCKETCAN = tuple(f.name for f in SOCKETCAN_ROWS)


@dataclass
class CampaignOptions:
    """The campaign.

    Attributes:
        out: output folder (faults.json, faults.md).
        faults: row names to run (default: the whole MATRIX).
        bus: "virtual" (one process, lockstep, errors on the true pose) or a python-can interface for
            two processes ("socketcan"; rows SOCKETCAN_ROWS too; errors on the gateway's estimate).
        channel: the channel with a non-virtual bus.
        scenario: shipped scenario name or file (default test1: the paper's Test 1).
        plant: plant profile (default ideal: the bounds are the model's own).
        fault_at_s: gateway time of the fault, s.
        resume_after_s: the first resume this long after the fault, s (then every 0.5 s).
        settle_s: the error after the resume is measured over this long (the pull-away from rest is in
            it), s.
        tail_s: then the run goes on this long more; the error over it says whether the robot tracks
            again once under way, s.
        perception_required: the gateway's ``[service] perception_required`` during the campaign
            ("always": a perception fault stops the robot; the shipped "behaviour" only while a
            behaviour depends on perception, which Test 1 never does).
        seed: seed of the plant's random models.
        progress: called with each finished row (None: quiet).
    """

    out: Path = Path("faults-out")
    faults: tuple[str, ...] = FAULT_NAMES
    bus: str = "virtual"
    channel: str = "vcan0"
    scenario: str = "test1"
    plant: str = "ideal"
    fault_at_s: float = 2.0
    resume_after_s: float = 3.0
    settle_s: float = 5.0
    tail_s: float = 3.0
    perception_required: str = "always"
    seed: int = 0
    progress: Callable[[dict], None] | None = None

    def __post_init__(self) -> None:
        known = FAULT_NAMES + (EXTRA_SOCKETCAN if self.bus != "virtual" else ())
        unknown = [f for f in self.faults if f not in known]
        if unknown:
            raise ValueError(f"unknown fault(s) {unknown} with bus {self.bus}; known: {', '.join(known)}")
        if not (self.fault_at_s > 0.5 and self.resume_after_s > 0 and self.settle_s > 0 and self.tail_s >= 0):
            raise ValueError("fault_at_s must be > 0.5 s, resume_after_s and settle_s > 0, tail_s >= 0")


@dataclass
class FaultRow:
    """One fault's result (module docstring)."""

    fault: str
    what: str
    detected: bool
    detected_by: str
    reaction_s: float | None
    recovered: bool
    max_error_after_resume_m: dict[str, float | None]
    max_yaw_error_after_resume_deg: float | None
    within_bounds: bool
    max_error_tracking_m: dict[str, float | None]
    max_yaw_error_tracking_deg: float | None
    tracks_again: bool
    lost: str
    stop_reasons: list[str] = field(default_factory=list)
    resume_s: float | None = None
    counters: dict[str, Any] = field(default_factory=dict)
    errors_on: str = "plant"
    wall_s: float = 0.0


def _counters(gw: Gateway) -> dict[str, Any]:
    """The gateway's counters that a fault can move (flat, numbers)."""
    st = gw.status()
    mon = st["can_monitor"]
    out: dict[str, Any] = {
        "frame_errors": sum(st["frame_errors"].values()),
        "handling_errors": sum(st["handling_errors"].values()),
        "duplicate_tpdo": sum(mon["duplicate_producer"].values()),
        "foreign_nmt": mon["foreign_nmt"],
        "foreign_master": sum(mon["foreign_master"].values()),
        "emcy": mon["emcy"]["frames"],
        "obstacle_rejects": sum(st["obstacle_rejects"].values()),
        "obstacles_rate_limited": st["obstacles_rate_limited"],
        "inbox_dropped": sum(sum(v.values()) for v in st["inbox_dropped"].values()),
        "bad_commands": gw.intake.errors["bad_command"],
        "statuswords_masked": sum(st["statuswords_masked"].values()),
    }
    est = getattr(gw.estimator, "counters", {})
    for key in ("ins_gated", "ins_bad_status", "ins_bad_position_type", "ins_reinit"):
        out[key] = int(est.get(key, 0))
    return out


class _Attacker:
    """Zenoh sessions of the campaign: an attacker (garbage, floods, oversize) and an operator (resume)."""

    def __init__(self, stack: ExitStack, endpoint: str) -> None:
        self.session = zenoh.open(load_config(listen=[], connect=[endpoint]))
        stack.callback(self.session.close)
        self.operator = zenoh.open(load_config(listen=[], connect=[endpoint]))
        stack.callback(self.operator.close)
        self._att = sender_attachment(ATTACKER)
        self._big = b"{" + b" " * (1 << 20) + b"}"
        self.sent = 0

    def burst(self, kind: str, perception_clock_s: float, period_s: float) -> None:
        """One control period's worth of the attack ``kind``."""
        s, att = self.session, self._att
        if kind == "garbage":
            n = max(1, round(100 * period_s))
            for _ in range(n):
                s.put(KEY_OBSTACLES, b"\x00garbage{", attachment=att)
        elif kind == "flood":
            ev = ObstacleEvent("flood", perception_clock_s, 20.0, 50.0, 0.5, 0.5, 0.5, "box")
            payload = encode_obstacle_event(ev)
            for _ in range(round(10_000 * period_s)):
                s.put(KEY_OBSTACLES, payload, attachment=att)
            for _ in range(round(1_000 * period_s)):
                s.put(KEY_COMMAND, b'{"command": "explode"}', attachment=att)
            n = round(11_000 * period_s)
        elif kind == "oversize":
            n = max(1, round(125 * period_s))
            for _ in range(n):
                s.put(KEY_OBSTACLES, self._big, attachment=att)
                s.put(KEY_COMMAND, self._big, attachment=att)
            n *= 2
        else:
            raise ValueError(kind)
        self.sent += n

    def resume(self) -> None:
        self.operator.put(KEY_COMMAND, b'{"command": "resume"}', attachment=sender_attachment(OPERATOR))


def _service_config(opts: CampaignOptions, plant: Any) -> ServiceConfig:
    """The shipped service configuration in lockstep, with the campaign's scenario and perception rule,
    and the INS latency of the plant profile's INS (as on the robot, where ``ins_latency_s`` is the
    datasheet figure of the INS fitted: the ideal plant's INS has none, and assuming the SPAN's 20 ms
    there would shift every fused position by 20 ms of travel, 3 cm at 1.5 m/s)."""
    base = load_service_config()
    return dataclasses.replace(
        base,
        clock="lockstep",
        scenario=opts.scenario,
        perception_required=opts.perception_required,
        ins_latency_s=float(plant.ins.latency_s),
    )


def _wait_perception(gw: Gateway, timeout_s: float = 5.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not gw.obstacles.perception_alive:
        gw.poll_zenoh(CycleTick(0, 0.0, 0.0))
        time.sleep(0.02)


class _EmbeddedPlant:
    """The plant side in this process (lockstep over the in-process ``local`` bus): faults applied at once,
    errors on the plant's true pose."""

    true_pose = True

    def __init__(
        self, stack: ExitStack, opts: CampaignOptions, plant: Any, scenario: Any, endpoint: str
    ) -> None:
        tag = f"faults-{os.getpid()}-{time.monotonic_ns()}"
        self.can_cfg = with_interface(load_can_config(), LOCAL_INTERFACE, prefix=tag)
        direct = DirectBuses(self.can_cfg)
        stack.callback(direct.shutdown)
        psess = zenoh.open(load_config(listen=[], connect=[endpoint]))
        stack.callback(psess.close)
        pcfg = PerceptionStandInConfig()
        perception = ZenohPerceptionStandIn(psess, lambda pub: PerceptionStandIn(scenario, pcfg, pub, 0.0))
        stack.callback(perception.close)
        emu_cfg = EmulatorConfig(clock="lockstep", status_period_s=0.0)
        self.side = PlantSide(
            self.can_cfg, scenario, direct, emu_cfg, perception, plant=plant, seed=opts.seed
        )

    def pump(self) -> None:
        self.side.emulator.poll(0.0)

    def inject(self, kind: str, arg: int = 0) -> None:
        self.side.inject(kind, arg)

    def pose(self, rec: CycleRecord) -> np.ndarray:
        return np.asarray(self.side.emulator.physics.state[:3], float)


class _ProcessPlant:
    """The plant side as a second process (``python -m hil_gateway.commands.plant_side``) on a real bus
    (``--bus socketcan``, inside scripts/uml-run): plant faults go in its fault script (plant time =
    gateway time + one period), the emulator stop / kill rows signal the process; errors on the
    gateway's estimate (the true pose is in the other process)."""

    true_pose = False

    def __init__(
        self, stack: ExitStack, opts: CampaignOptions, spec: FaultSpec, endpoint: str, period_s: float
    ) -> None:
        self.opts, self.endpoint = opts, endpoint
        self.can_cfg = with_interface(load_can_config(), opts.bus, opts.channel)
        self.tmp = Path(tempfile.mkdtemp(prefix="hil-faults-"))
        script: list[Fault] = []
        if spec.plant is not None:
            script.append(Fault(opts.fault_at_s + period_s, *spec.plant))
            if spec.restore_after_s is not None:
                script.append(Fault(opts.fault_at_s + spec.restore_after_s + period_s, "restore"))
        self.proc = self._start(script)
        stack.callback(self.stop)

    def _start(self, script: list[Fault]) -> subprocess.Popen:
        o = self.opts
        ready = self.tmp / f"ready-{time.monotonic_ns()}"
        cmd = [
            sys.executable, "-m", "hil_gateway.commands.plant_side", "--scenario", o.scenario, "--bus", o.bus,
            "--channel", o.channel, "--clock", "lockstep", "--zenoh-connect", self.endpoint,
            "--report", str(self.tmp / "plant.json"), "--ready-file", str(ready), "--plant", o.plant,
            "--seed", str(o.seed),
        ]  # fmt: skip
        if script:
            cmd += ["--faults", json.dumps([asdict(f) for f in script])]
        return start_plant_process(cmd, ready)

    def pump(self) -> None:
        pass

    def inject(self, kind: str, arg: int = 0) -> None:
        """The process-level rows (the plant faults are scripted)."""
        if kind == "emulator_stop":
            self.proc.send_signal(signal.SIGSTOP)
        elif kind == "emulator_kill":
            self.proc.kill()
            self.proc.wait()
        elif kind == "restore":
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGCONT)
            else:
                self.proc = self._start([])  # a new emulator process (the plant starts over)

    def pose(self, rec: CycleRecord) -> np.ndarray:
        return np.asarray(rec.x[:3], float)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def run_fault(spec: FaultSpec, opts: CampaignOptions) -> FaultRow:
    """One fault's mission (module docstring); returns its row."""
    wall0 = time.monotonic()
    plant = load_plant_profile(opts.plant)
    scenario = load_scenario(opts.scenario)
    cfg = _service_config(opts, plant)
    period = float(load_can_config().control_period_s)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    t_fault = opts.fault_at_s
    t_restore = t_fault + spec.restore_after_s if spec.restore_after_s is not None else None
    with ExitStack() as stack:
        side: _EmbeddedPlant | _ProcessPlant
        if opts.bus == "virtual":
            side = _EmbeddedPlant(stack, opts, plant, scenario, endpoint)
        else:
            side = _ProcessPlant(stack, opts, spec, endpoint, period)
        pump = side.pump if opts.bus == "virtual" else None

        def start_gateway() -> tuple[Gateway, ExitStack]:
            gstack = ExitStack()
            g = open_service(
                gstack, cfg, side.can_cfg, scenario, zenoh_listen=[endpoint], zenoh_connect=[], pump=pump
            )
            _wait_perception(g)
            return g, gstack

        gw, gstack = start_gateway()
        stack.callback(lambda: gstack.close())
        attacker = _Attacker(stack, endpoint)
        time.sleep(0.3)  # the attacker's and operator's declarations reach the gateway
        sched = LockstepScheduler(period)
        before: dict[str, Any] = {}
        errors: list[tuple[float, np.ndarray]] = []
        state: dict[str, Any] = {
            "injected": False,
            "restored": False,
            "restarted_at": None,
            "next_resume": None,
        }
        t_end = t_fault + opts.resume_after_s + 8.0  # extended once the robot runs again
        t_s = 0.0
        while t_s < t_end:
            tick = sched.wait_next()
            t_s = tick.t_s
            if not state["injected"] and t_s >= t_fault:
                state["injected"] = True
                before = _counters(gw)
                if spec.plant is not None and (
                    opts.bus == "virtual" or spec.plant[0].startswith("emulator_")
                ):
                    side.inject(*spec.plant)
                if spec.gateway == "sigterm":
                    gw.shutdown_requested = True
                state["next_resume"] = t_fault + opts.resume_after_s
            if spec.zenoh is not None and state["injected"] and not state["restored"]:
                attacker.burst(spec.zenoh, gw.intake.now_s, period)
            if t_restore is not None and not state["restored"] and t_s >= t_restore:
                state["restored"] = True
                if spec.plant is not None and (
                    opts.bus == "virtual" or spec.plant[0].startswith("emulator_")
                ):
                    side.inject("restore")
            mode = gw.cycle(tick)
            rec = gw.last_record
            if rec is not None:
                _record_error(rec, side.pose(rec), errors)
            if spec.gateway == "sigterm" and mode is Mode.SHUTDOWN and gw.shutdown_done:
                state["sigterm"] = (gw.supervisor.events[-1][0] if gw.supervisor.events else t_s, t_s)
                state["old"] = (_counters(gw), list(gw.supervisor.events))
                gstack.close()
                gw, gstack = start_gateway()  # systemd's restart
                state["restarted_at"] = t_s
                continue
            nr = state["next_resume"]
            if nr is not None and t_s >= nr and spec.gateway is None:
                if gw.mode is Mode.SAFE_STOP:
                    attacker.resume()
                    state["next_resume"] = nr + 0.5
                elif _resumed_at(gw, t_fault) is not None:
                    state["next_resume"] = None
                elif gw.mode is Mode.RUNNING and nr >= t_fault + opts.resume_after_s:
                    attacker.resume()  # never stopped: the resume is refused (and logged)
                    state["next_resume"] = None
            if not state.get("t_res"):
                t_res = _resumed_at(gw, t_fault, state.get("restarted_at"))
                if t_res is None and spec.gateway is None and _stopped_at(gw, t_fault) is None:
                    t_res = t_fault + opts.resume_after_s if t_s >= t_fault + opts.resume_after_s else None
                if t_res is not None:  # running again (or never stopped): measure settle_s, then end
                    state["t_res"] = t_res
                    t_end = t_res + opts.settle_s + opts.tail_s + 2 * period
        after = _counters(gw)
        row = _row(spec, opts, gw, state, before, after, errors, time.monotonic() - wall0)
        row.errors_on = "plant" if side.true_pose else "estimate"
        return row


def _record_error(rec: CycleRecord, pose: np.ndarray, out: list[tuple[float, np.ndarray]]) -> None:
    """Running cycles with a controller step: ``pose`` (X, Y, yaw) minus the reference (yaw wrapped)."""
    if rec.mode is not Mode.RUNNING or rec.command is None:
        return
    x_ref = np.asarray(rec.command.info.get("x_ref", np.full(3, np.nan)), float)
    e = np.asarray(pose, float) - x_ref
    e[2] = math.remainder(float(e[2]), 2.0 * math.pi)
    out.append((rec.t_s, e))


def _stopped_at(gw: Gateway, t_fault: float) -> tuple[float, str] | None:
    for t, mode, why in gw.supervisor.events:
        if t >= t_fault - 1e-9 and mode == Mode.SAFE_STOP.value:
            return t, why
    return None


def _resumed_at(gw: Gateway, t_fault: float, restarted_at: float | None = None) -> float | None:
    """Gateway time the robot ran again after the fault (a resume, or a restarted service's start-up)."""
    want = "start-up complete" if restarted_at is not None else "resumed"
    for t, mode, why in gw.supervisor.events:
        if t >= t_fault and mode == Mode.RUNNING.value and why == want:
            return t
    return None


def _row(
    spec: FaultSpec,
    opts: CampaignOptions,
    gw: Gateway,
    state: dict[str, Any],
    before: dict[str, Any],
    after: dict[str, Any],
    errors: list[tuple[float, np.ndarray]],
    wall_s: float,
) -> FaultRow:
    t_fault = opts.fault_at_s
    delta = {k: after[k] - before.get(k, 0) for k in after if after[k] != before.get(k, 0)}
    stop_reasons: list[str] = []
    if spec.gateway == "sigterm":
        old_counters, old_events = state.get("old", ({}, []))
        t_disabled = state.get("sigterm", (None, None))[1]
        detected = t_disabled is not None
        detected_by = "shutdown: braked to rest, drives disabled" if detected else "-"
        reaction = (t_disabled - t_fault) if detected else None
        t_res = _resumed_at(gw, t_fault, state.get("restarted_at"))
        delta = {
            k: old_counters[k] - before.get(k, 0) for k in old_counters if old_counters[k] != before.get(k, 0)
        }
    else:
        stop = _stopped_at(gw, t_fault)
        t_res = _resumed_at(gw, t_fault)
        if stop is not None:
            reaction = stop[0] - t_fault
            stop_reasons = stop[1].split(",")
            detected, detected_by = True, "safe stop: " + _short_reasons(stop_reasons)
        else:
            reaction = None
            moved = {k: v for k, v in delta.items() if k not in ("handling_errors",)}
            detected = bool(moved)
            detected_by = "counted: " + ", ".join(f"{k} +{v}" for k, v in moved.items()) if moved else "-"
            if spec.name == "none":
                detected_by = "nothing to detect" if not moved else detected_by
    stopped = reaction is not None
    if not stopped:  # nothing to resume from: the window starts where the resume was sent
        t_res = t_fault + opts.resume_after_s
    ex, ey, eyaw = _max_errors(errors, t_res, t_res + opts.settle_s if t_res is not None else None)
    tx, ty, tyaw = _max_errors(
        errors,
        t_res + opts.settle_s if t_res is not None else None,
        t_res + opts.settle_s + opts.tail_s if t_res is not None else None,
    )
    runs_at_end = gw.mode is Mode.RUNNING
    resumed_ok = t_res is not None and not any(
        mode == Mode.SAFE_STOP.value and t > t_res for t, mode, _ in gw.supervisor.events
    )
    recovered = bool(runs_at_end and resumed_ok and ex is not None)
    lost = []
    if stopped and t_res is not None:
        lost.append(f"{t_res - t_fault:.2f} s stopped")
    if spec.gateway == "sigterm":
        lost.append("the process (restarted)")
    for key, label in (
        ("frame_errors", "frames dropped"),
        ("inbox_dropped", "zenoh messages dropped unstored"),
        ("obstacle_rejects", "obstacle messages rejected"),
        ("obstacles_rate_limited", "obstacle events rate-limited"),
        ("bad_commands", "bad commands"),
    ):
        if delta.get(key):
            lost.append(f"{delta[key]} {label}")
    return FaultRow(
        fault=spec.name,
        what=spec.what,
        detected=detected,
        detected_by=detected_by,
        reaction_s=None if reaction is None else round(reaction, 4),
        recovered=recovered,
        max_error_after_resume_m={"x": ex, "y": ey},
        max_yaw_error_after_resume_deg=eyaw,
        within_bounds=_within(ex, ey, eyaw),
        max_error_tracking_m={"x": tx, "y": ty},
        max_yaw_error_tracking_deg=tyaw,
        tracks_again=recovered and _within(tx, ty, tyaw),
        lost="; ".join(lost) if lost else "nothing",
        stop_reasons=stop_reasons,
        resume_s=None if t_res is None else round(t_res, 4),
        counters=delta,
        wall_s=round(wall_s, 1),
    )


def _short_reasons(reasons: list[str], keep: int = 3) -> str:
    """Stop reasons for the table: the first few, then how many more (a bus-off stales 33 streams)."""
    if len(reasons) <= keep + 1:
        return ", ".join(reasons)
    return ", ".join(reasons[:keep]) + f" and {len(reasons) - keep} more"


def _max_errors(
    errors: list[tuple[float, np.ndarray]], t0: float | None, t1: float | None
) -> tuple[float | None, float | None, float | None]:
    """Largest |X|, |Y| error (m) and |yaw| error (deg) of the cycles in [t0, t1] (None: no cycle)."""
    if t0 is None or t1 is None:
        return None, None, None
    window = [e for t, e in errors if t0 - 1e-9 <= t <= t1 + 1e-9]
    if not window:
        return None, None, None
    a = np.abs(np.array(window))
    return float(a[:, 0].max()), float(a[:, 1].max()), float(np.degrees(a[:, 2].max()))


def _within(ex: float | None, ey: float | None, eyaw: float | None) -> bool:
    """Within the paper's Test 1 bounds (every figure known)."""
    if ex is None or ey is None or eyaw is None:
        return False
    return ex <= TEST1_BOUNDS[0] and ey <= TEST1_BOUNDS[1] and eyaw <= TEST1_BOUNDS[2]


def run_campaign(opts: CampaignOptions) -> list[FaultRow]:
    """Every selected fault in turn; writes DIR/faults.json and DIR/faults.md; returns the rows."""
    rows = []
    wall0 = time.monotonic()
    for spec in MATRIX + SOCKETCAN_ROWS:
        if spec.name not in opts.faults:
            continue
        row = run_fault(spec, opts)
        rows.append(row)
        if opts.progress is not None:
            opts.progress(asdict(row))
    write_report(rows, opts, time.monotonic() - wall0)
    return rows


def _fmt(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _errs(err: dict[str, float | None], yaw: float | None, ok: bool) -> str:
    return f"{_fmt(err['x'], 4)} / {_fmt(err['y'], 4)} / {_fmt(yaw, 2)} {'(in)' if ok else '(OUT)'}"


def markdown_table(rows: list[FaultRow], settle_s: float = 5.0) -> str:
    """The rows as a Markdown table (README, DIR/faults.md)."""
    head = (
        "| fault | detected | reaction (s) | recovered | max error X / Y (m) / yaw (deg), "
        f"{settle_s:g} s after the resume | after that | lost |\n|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        lines.append(
            f"| {r.fault} | {'yes' if r.detected else 'NO'}: {r.detected_by} | {_fmt(r.reaction_s, 2)} | "
            f"{'yes' if r.recovered else 'NO'} | "
            f"{_errs(r.max_error_after_resume_m, r.max_yaw_error_after_resume_deg, r.within_bounds)} | "
            f"{_errs(r.max_error_tracking_m, r.max_yaw_error_tracking_deg, r.tracks_again)} | {r.lost} |"
        )
    return head + "\n".join(lines) + "\n"


def write_report(rows: list[FaultRow], opts: CampaignOptions, wall_s: float) -> None:
    """DIR/faults.json (rows + the campaign's settings) and DIR/faults.md (the table)."""
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {k: v for k, v in asdict(opts).items() if k not in ("out", "progress")}
    doc = {
        "settings": settings,
        "bounds_test1": {"x_m": TEST1_BOUNDS[0], "y_m": TEST1_BOUNDS[1], "yaw_deg": TEST1_BOUNDS[2]},
        "wall_s": round(wall_s, 1),
        "rows": [asdict(r) for r in rows],
    }
    (out / "faults.json").write_text(json.dumps(doc, indent=2, default=str))
    errors_on = "plant's true pose" if opts.bus == "virtual" else "gateway's estimate"
    md = (
        f"# Fault campaign ({opts.scenario}, plant {opts.plant}, lockstep, bus {opts.bus})\n\n"
        f"Fault at {opts.fault_at_s} s (gateway clock), resume from {opts.resume_after_s} s after it, "
        f"error measured on the {errors_on} over the {opts.settle_s} s after the resume and the "
        f"{opts.tail_s} s after that; (in) / (OUT): within the paper's Test 1 bounds "
        f"{TEST1_BOUNDS[0]} m / {TEST1_BOUNDS[1]} m / {TEST1_BOUNDS[2]} deg or not.\n\n"
        + markdown_table(rows, opts.settle_s)
    )
    (out / "faults.md").write_text(md)
