"""``hil-gateway demo``: gateway + plant emulator + perception stand-in, with the report written to DIR.

Embedded default (no options): python-can ``virtual`` buses in one process, zenoh peers on 127.0.0.1
(a free port), lockstep clock: the gateway sends SYNC, the in-process emulator (``DirectBuses``, pumped
synchronously) advances one period and answers; obstacle events travel over zenoh for real.
``bus="socketcan"``: the plant side runs as a separate process (``python -m hil_gateway.commands.plant_side``)
on the given channel. ``clock="realtime"``: wall-clock periods (embedded: the emulator runs in a thread).

Output: DIR/metrics.json (the sim's keys plus deadline_misses, frame_errors, collisions, safe_stops, ...),
the controller report's PNG plots, DIR/can_trace.log (candump -L format, via hil_gateway.traces),
DIR/obstacle_events.jsonl (every obstacle event the gateway accepted, with its cycle; for replay-check),
DIR/telemetry.mcap + DIR/telemetry.csv (Foxglove / PlotJuggler, hil_gateway.traces.telemetry) and
DIR/plant.json (what the plant saw).
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil_gateway.can.batch_io import SocketcanBatch, batch_io_for
from hil_gateway.can.buses import with_interface
from hil_gateway.can.config import load_can_config
from hil_gateway.can.local_bus import LOCAL_INTERFACE
from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.controller import EventMpcController
from hil_gateway.hil.bus_plot import BusRecordLog, write_bus_plots
from hil_gateway.hil.plant_side import DirectBuses, Fault, PlantReport, PlantSide
from hil_gateway.hil.report import RunLog, completion_metrics, compute_metrics, write_metrics, write_plots
from hil_gateway.model.params import load_robot_params
from hil_gateway.rt import (
    HARNESS_FIFO_PRIORITY,
    cpu_clock_step_s,
    prepare_process,
    set_fifo_priority,
    set_normal_policy,
)
from hil_gateway.service.config import ServiceConfig, load_service_config
from hil_gateway.service.gateway import Gateway
from hil_gateway.service.record import CycleRecord
from hil_gateway.service.runner import make_scheduler, open_service, run_loop
from hil_gateway.service.scheduler import CycleTick
from hil_gateway.service.status import frame_errors
from hil_gateway.service.supervisor import Mode
from hil_gateway.traces.socketcan_rx import socket_drops
from hil_gateway.world.scenario import load_scenario

TRACE_NAME = "can_trace.log"
TAP_INTERVAL_S = 0.02
"""How often the SocketCAN trace tap drains its sockets, s (one control period)."""
TAP_NICE = 10
"""Nice increment of the trace tap process."""
TAP_START_TIMEOUT_S = 60.0
"""How long the trace tap may take to open its buses (and to finish its file at the end), s."""
WALL_CHECK_CYCLES = 25
"""The run's wall-time limit (``max_wall_s``) is checked every this many cycles."""
TAP_RCVBUF_BYTES = 8 << 20
"""Receive buffer the trace tap asks for, bytes: frames queue there between drains (the kernel caps it at
net.core.rmem_max without CAP_NET_ADMIN: about 270 CAN frames, 36 ms of a run's traffic)."""


@dataclass
class DemoOptions:
    """One demo run.

    Attributes:
        scenario: shipped scenario name or a scenario file.
        out: output folder.
        bus: "virtual" (embedded) or a python-can interface for separate processes ("socketcan").
        channel: channel for every bus with a non-virtual interface (e.g. "vcan0").
        clock: "lockstep" or "realtime".
        duration_s: stop after this mission time, s (None: the scenario's duration).
        perception_latency_s, perception_range_m: perception stand-in settings (range None: scenario's).
        faults: scripted faults (plant_side.Fault) for fault tests.
        resume_at_s: send the resume command at these run times (s of the gateway clock).
        plots: write the PNG plots.
        trace: write the CAN trace.
        service: overrides of the service configuration (default: shipped gateway.toml with the clock set).
        run_limit_s: end the run at this run-clock time at the latest, s (None: duration + 20 s). The
            mission time stands still during a safe stop, so a stopped run ends here.
        max_wall_s: give up (and report not completed) after this wall time, s.
        controller: the gateway's controller configuration (its dt_s is set to the control period);
            None: the scenario's preset.
        plant: plant profile name or file (None: ``DEFAULT_PLANT_PROFILE``).
        seed: seed of the plant's random models.
        telemetry: write DIR/telemetry.mcap (Foxglove) and DIR/telemetry.csv (PlotJuggler) from the
            cycle records (hil_gateway.traces.telemetry).
        zenoh_connect: zenoh endpoints the gateway's peer connects to besides its own loopback one, e.g.
            ``tcp/127.0.0.1:7447`` of a zenoh-bridge-ros2dds (the ROS 2 topics, docs/service.md).
        rt_priority: realtime clock only: SCHED_FIFO priority of the gateway's control thread for the run
            (None: SCHED_OTHER). As on the robot, where the gateway's thread has SCHED_FIFO
            (deploy/gateway.toml ``[rt]``) and the plant is other hardware: the priority is set after the
            plant side and the trace tap started, so they keep the normal policy and take the CPU the
            gateway leaves. Without the privilege the run goes on; metrics.json ``rt`` says what happened.
    """

    scenario: str = "test4"
    out: Path = Path("demo-out")
    bus: str = "virtual"
    channel: str | None = None
    clock: str = "lockstep"
    duration_s: float | None = None
    perception_latency_s: float = 0.1
    perception_range_m: float | None = None
    faults: list[Fault] = field(default_factory=list)
    resume_at_s: list[float] = field(default_factory=list)
    plots: bool = True
    trace: bool = True
    service: ServiceConfig | None = None
    run_limit_s: float | None = None
    max_wall_s: float = 1800.0
    controller: ControllerConfig | None = None
    plant: str | None = None
    seed: int = 0
    telemetry: bool = True
    zenoh_connect: list[str] = field(default_factory=list)
    rt_priority: int | None = HARNESS_FIFO_PRIORITY


def free_tcp_port() -> int:
    """A free TCP port on 127.0.0.1 (for the demo's private zenoh peer)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_plant_process(cmd: list[str], ready: Path, timeout_s: float = 60.0) -> subprocess.Popen:
    """Start the plant-side process ``cmd`` and wait until it creates its ``ready`` file (RuntimeError
    when it exits first or ``timeout_s`` passes)."""
    proc = subprocess.Popen(cmd)
    end = time.monotonic() + timeout_s
    while not ready.exists():
        if proc.poll() is not None or time.monotonic() > end:
            raise RuntimeError(f"plant side did not start (exit {proc.poll()})")
        time.sleep(0.05)
    return proc


def _recorder(path: Path, can_cfg: Any):
    from hil_gateway.traces.record import gateway_trace_recorder

    return gateway_trace_recorder(path, can_cfg)  # with its bus map (TRACE.buses.json), docs/traces.md


@dataclass
class CycleLog:
    """Every cycle of the run, one list entry per cycle (SI units): a gateway hook fed the CycleRecords.

    ``feedback_to_command_s`` has an entry only for the cycles that read feedback.
    """

    t_s: list[float] = field(default_factory=list)
    mission_t_s: list[float] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    u_nm: list[np.ndarray] = field(default_factory=list)
    gamma: list[int] = field(default_factory=list)
    behaviour: list[str] = field(default_factory=list)
    solve_s: list[float] = field(default_factory=list)
    solver_ok: list[bool] = field(default_factory=list)
    tracking_error: list[np.ndarray] = field(default_factory=list)
    track_m: list[float] = field(default_factory=list)
    body_raise_m: list[float] = field(default_factory=list)
    feedback_to_command_s: list[float] = field(default_factory=list)

    def __call__(self, rec: CycleRecord) -> None:
        self.t_s.append(rec.t_s)
        self.mission_t_s.append(rec.mission_t_s)
        self.mode.append(rec.mode.value)
        self.x.append(rec.x)
        self.u_nm.append(rec.torque_nm)
        self.gamma.append(rec.gamma)
        self.behaviour.append(rec.behaviour)
        self.solve_s.append(rec.solve_s)
        self.solver_ok.append(rec.solver_ok)
        self.tracking_error.append(rec.tracking_error)
        self.track_m.append(rec.track_m)
        self.body_raise_m.append(rec.body_raise_m)
        if rec.feedback_to_command_s is not None:
            self.feedback_to_command_s.append(rec.feedback_to_command_s)


@dataclass
class DemoResult:
    """The metrics, the plant's report, the gateway (for its counters), the controller's run log (the
    running cycles) and the log of every cycle."""

    metrics: dict
    plant: PlantReport
    gateway: Gateway
    log: RunLog
    cycle_log: CycleLog


def _service_config(opts: DemoOptions) -> ServiceConfig:
    base = opts.service or load_service_config()
    return dataclasses.replace(base, clock=opts.clock, scenario=opts.scenario)


def run_demo(opts: DemoOptions) -> DemoResult:
    """Run the demo and write its report; returns the metrics and the objects for tests to inspect."""
    from hil_gateway.hil.perception_standin import (
        PerceptionStandIn,
        PerceptionStandInConfig,
        ZenohPerceptionStandIn,
    )
    from hil_gateway.perception.zenoh_link import load_config
    from plant_emulator.config import EmulatorConfig
    from plant_emulator.profile import load_plant_profile

    plant = load_plant_profile(opts.plant)  # a bad profile fails before anything starts
    if opts.seed < 0:
        raise ValueError(f"seed must be >= 0, got {opts.seed}")
    if opts.rt_priority is not None and not 1 <= opts.rt_priority <= 99:
        raise ValueError(f"rt_priority must be 1..99 or None, got {opts.rt_priority}")
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(opts.scenario)
    cfg = _service_config(opts)
    base_cfg = load_can_config()
    if opts.bus == "virtual":
        tag = f"demo-{os.getpid()}-{time.monotonic_ns()}"
        # realtime: both device groups on one in-process wire, so the emulator thread can block on it
        channel = tag if opts.clock == "realtime" else None
        can_cfg = with_interface(base_cfg, LOCAL_INTERFACE, channel=channel, prefix=tag)
    else:
        can_cfg = with_interface(base_cfg, opts.bus, opts.channel or "vcan0")
    period = can_cfg.control_period_s
    duration = opts.duration_s if opts.duration_s is not None else scenario.duration_s
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    controller = None
    if opts.controller is not None:
        ctl_cfg = dataclasses.replace(opts.controller, dt_s=period)
        controller = EventMpcController(ctl_cfg, load_robot_params(), scenario)
    ctl_name = opts.controller.name if opts.controller is not None else scenario.controller
    ctl_solver = opts.controller.solver if opts.controller is not None else "rti"
    runlog = RunLog(
        scenario=scenario.name,
        controller=ctl_name,
        solver=ctl_solver,
        wheel_radius_m=load_robot_params().wheel_radius_m,
    )
    plant_report = PlantReport()
    wall0 = time.monotonic()
    with ExitStack() as stack:
        recorder = None
        if opts.trace and opts.bus == "virtual":  # over real buses a process of its own records
            recorder = _recorder(out / TRACE_NAME, can_cfg)
            stack.callback(recorder.stop)
        side: PlantSide | None = None
        proc: subprocess.Popen | None = None
        pump = None
        plant_cpu_s = [0.0]  # the embedded lockstep plant's CPU time, s (its pump calls)

        def service() -> Gateway:  # the gateway's zenoh peer listens on `endpoint`
            kw = {
                "zenoh_listen": [endpoint],
                "zenoh_connect": list(opts.zenoh_connect),
                "pump": pump,
                "controller": controller,
            }
            return open_service(stack, cfg, can_cfg, scenario, **kw)

        emu_thread: threading.Thread | None = None
        emu_stop = threading.Event()
        if opts.bus == "virtual":
            import zenoh

            direct = DirectBuses(can_cfg, recorder)
            stack.callback(direct.shutdown)

            # the gateway's zenoh peer listens on `endpoint`; the perception stand-in connects to it
            def make_perception():
                sess = zenoh.open(load_config(listen=[], connect=[endpoint]))
                stack.callback(sess.close)
                pcfg = PerceptionStandInConfig(
                    latency_s=opts.perception_latency_s, detection_range_m=opts.perception_range_m
                )
                # realtime stamps: the plant side sets the offset every period (PlantSide._on_period)
                zp = ZenohPerceptionStandIn(sess, lambda pub: PerceptionStandIn(scenario, pcfg, pub))
                stack.callback(zp.close)
                return zp

            emu_cfg = EmulatorConfig(clock=opts.clock, status_period_s=0.0)
            if opts.clock == "lockstep":

                def pump() -> None:  # the plant's share of the one thread's CPU is counted apart
                    c0 = time.thread_time()
                    side.emulator.poll(0.0)
                    plant_cpu_s[0] += time.thread_time() - c0

            gw = service()
            perception = make_perception()
            side = PlantSide(
                can_cfg, scenario, direct, emu_cfg, perception, opts.faults, plant=plant, seed=opts.seed
            )
            if opts.clock == "realtime":
                emu_thread = threading.Thread(
                    target=side.emulator.run, kwargs={"should_stop": emu_stop.is_set}, daemon=True
                )
                emu_thread.start()
        else:
            if opts.trace:  # separate processes: a tap socket per wire sees both directions, from the start
                stack.enter_context(_TapProcess(can_cfg, out / TRACE_NAME))
            gw = service()
            tmp = Path(tempfile.mkdtemp(prefix="hil-demo-"))
            rep_path, ready = tmp / "plant.json", tmp / "ready"
            cmd = [
                sys.executable,
                "-m",
                "hil_gateway.commands.plant_side",
                "--scenario",
                opts.scenario,
                "--bus",
                opts.bus,
                "--channel",
                opts.channel or "vcan0",
                "--clock",
                opts.clock,
                "--zenoh-connect",
                endpoint,
                "--perception-latency-s",
                str(opts.perception_latency_s),
                "--report",
                str(rep_path),
                "--ready-file",
                str(ready),
                "--plant",
                plant.source,
                "--seed",
                str(opts.seed),
            ]
            if opts.perception_range_m is not None:
                cmd += ["--perception-range-m", str(opts.perception_range_m)]
            if opts.faults:
                cmd += ["--faults", json.dumps([asdict(f) for f in opts.faults])]
            proc = start_plant_process(cmd, ready)
        events_log = None
        if opts.trace:  # the accepted obstacle events, for hil-gateway replay-check (docs/traces.md)
            from hil_gateway.traces.obstacle_log import EVENTS_NAME, ObstacleEventLog

            events_log = ObstacleEventLog(out / EVENTS_NAME)
            stack.callback(events_log.close)
            gw.add_hook(events_log)
        cycle_log = CycleLog()
        gw.add_hook(cycle_log)
        bus_log = BusRecordLog()
        gw.add_hook(bus_log)
        telemetry = None
        if opts.telemetry:  # MCAP for Foxglove, wide CSV for PlotJuggler (docs/traces.md, "Telemetry")
            from hil_gateway.traces.telemetry import Telemetry

            # lockstep: written in the hook (one thread, no GIL hand-over per record); realtime: a thread
            telemetry = Telemetry(out, scenario, background=opts.clock == "realtime")
            stack.callback(telemetry.close)
            gw.add_hook(telemetry)
        # let zenoh connect and the perception token propagate before the first cycle
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end:
            gw.poll_zenoh(CycleTick(0, 0.0, 0.0))
            if gw.obstacles.perception_alive:
                break
            time.sleep(0.02)
        sched = make_scheduler(cfg, period)
        resumes = sorted(opts.resume_at_s)
        # errors on the plant's true pose where the plant is in this process and in step with the gateway
        # (embedded lockstep: after a cycle the plant is at the instant its feedback described), else on
        # the gateway's estimate
        true_pose = side is not None and opts.clock == "lockstep"

        def on_record(rec: CycleRecord) -> None:
            """The controller's run log (running cycles with a controller step) and the scripted resumes."""
            if rec.mode is Mode.RUNNING and rec.command is not None and rec.controller_t_s is not None:
                slip = side.emulator.physics.max_abs_slip if side is not None else math.nan
                runlog.add(
                    rec.controller_t_s,
                    side.emulator.physics.state.copy() if true_pose else rec.x,
                    rec.command,
                    track_actual_m=rec.track_m,
                    slip=slip,
                    measured=rec.x if true_pose else None,
                )
            while resumes and rec.t_s >= resumes[0]:
                resumes.pop(0)
                gw.apply_command("resume")

        gw.add_hook(on_record)
        run_limit = opts.run_limit_s if opts.run_limit_s is not None else duration + 20.0

        def done(g: Gateway) -> bool:
            t_s = g.last_record.t_s if g.last_record is not None else 0.0
            # the wall limit every WALL_CHECK_CYCLES (a clock read is a system call in User-Mode Linux)
            late = g.cycles % WALL_CHECK_CYCLES == 0 and time.monotonic() - wall0 > opts.max_wall_s
            if late or t_s >= run_limit:
                return True
            return g.mission_t_s >= duration - 1e-9

        rt = {"sched_fifo": "off: lockstep" if opts.clock != "realtime" else "off: not asked for"}
        rt["cpu_clock_step_ms"] = cpu_clock_step_s() * 1e3
        if opts.clock == "realtime" and opts.rt_priority is not None:
            rt["sched_fifo"] = set_fifo_priority(opts.rt_priority).line()
        cpu0 = time.process_time()
        try:
            res = run_loop(gw, sched, done=done)
        finally:
            set_normal_policy()
        run_cpu_s = time.process_time() - cpu0
        if telemetry is not None:
            telemetry.close()
        if side is not None:
            emu_stop.set()
            if emu_thread is not None:
                emu_thread.join(timeout=5.0)
            plant_report = side.finish()
            plant_report.cpu_s = plant_cpu_s[0] if opts.clock == "lockstep" else math.nan
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            try:
                plant_report = PlantReport(**json.loads(rep_path.read_text()))
            except (OSError, ValueError, TypeError):
                plant_report = PlantReport()
        # as hil-gateway sim: from the plant's true trajectory (report.completion_metrics)
        final = plant_report.final_state
        s_end = float(scenario.path.project(final[0], final[1])[0]) if len(final) >= 2 else math.nan
        true = np.asarray(plant_report.true_log, dtype=float).reshape(-1, 4)
        end = completion_metrics(true[:, 0], true[:, 1], true[:, 2], true[:, 3], scenario.path.length_m)
        completed = bool(end.pop("completed"))
        sched_stats = sched.stats.summary()
        lat = np.asarray(cycle_log.feedback_to_command_s) * 1e3
        extra = {
            "deadline_misses": int(sched.deadline_misses),
            "skipped_periods": int(sched.skipped_periods),
            "frame_errors": frame_errors(gw),
            "frame_errors_by_reason": dict(gw.codec.errors),
            "collisions": int(plant_report.collisions),
            "safe_stops": int(gw.supervisor.safe_stops),
            "safe_stop_events": [list(e) for e in gw.supervisor.events],
            "resumes": int(gw.supervisor.resumes),
            "max_abs_slip": float(plant_report.max_abs_slip),
            "obstacle_events_accepted": int(gw.obstacles.accepted),
            "obstacle_events_rejected": dict(gw.obstacles.rejected),
            "perception_published": int(plant_report.perception_published),
            "mission_time_s": float(gw.mission_t_s),
            **end,
            "final_s_m": s_end,
            "path_length_m": float(scenario.path.length_m),
            "run_cycles": int(res.cycles),
            "bus": opts.bus,
            "clock": opts.clock,
            "wall_s": time.monotonic() - wall0,
            "trace": TRACE_NAME if opts.trace else None,
            "obstacle_events_file": events_log.path.name if events_log is not None else None,
            "obstacle_events_recorded": int(events_log.written) if events_log is not None else 0,
            "telemetry": telemetry.summary() if telemetry is not None else None,
            "plant": plant_report.plant or plant.summary(opts.seed),
            "errors_measured_on": "plant" if true_pose else "estimate",
            "cycle_late_ms": {k: v for k, v in sched_stats.items() if k.startswith("late")},
            "cycle_busy_ms": {k: v for k, v in sched_stats.items() if k.startswith("busy")},
            "rt": rt,
            "cpu_per_period_ms": _cpu_split(
                res.cycles, run_cpu_s, plant_report, gw, cycle_log, side is not None, sched_stats
            ),
            "feedback_to_command_ms": {
                "p50": float(np.percentile(lat, 50)) if lat.size else None,
                "p99": float(np.percentile(lat, 99)) if lat.size else None,
                "max": float(lat.max()) if lat.size else None,
            },
        }
        metrics = compute_metrics(runlog, scenario, completed, dt_s=period, **extra)
        write_metrics(metrics, out)
        (out / "plant.json").write_text(json.dumps(asdict(plant_report)))
        if opts.plots and runlog.rows:
            write_plots(runlog, out, title=f"{scenario.name} over CAN ({opts.bus}, {opts.clock})")
    if opts.plots and bus_log.t_s:  # after the trace is closed
        trace = out / TRACE_NAME if opts.trace else None
        write_bus_plots(
            bus_log, trace, can_cfg, out, title=f"{scenario.name} over CAN ({opts.bus}, {opts.clock})"
        )
    return DemoResult(metrics, plant_report, gw, runlog, cycle_log)


def _cpu_split(
    periods: int,
    run_cpu_s: float,
    plant: PlantReport,
    gw: Gateway,
    cycle_log: CycleLog,
    embedded: bool,
    sched_stats: dict[str, float],
) -> dict[str, Any]:
    """CPU time per control period, ms: the gateway process (of which the controller step), the plant
    side, and the system calls and I/O wall time of the batched SocketCAN wires per period, each side;
    and the gateway cycle's mean busy wall time (plant in another process). On a robot PC with a core per
    process, the gateway's figure is what its core must give each period. Where the CPU clock ticks
    coarsely (metrics ``rt`` ``cpu_clock_step_ms``: 10 ms in User-Mode Linux) the CPU figures are tick
    samples; there the busy wall time of a SCHED_FIFO gateway, which the plant cannot preempt, is its
    compute time."""
    n = max(periods, 1)
    plant_ms = plant.cpu_s * 1e3 / n if math.isfinite(plant.cpu_s) and plant.cpu_s > 0 else None
    # embedded: one process; lockstep counts the plant's pump apart, realtime cannot (its own thread)
    gw_ms = run_cpu_s * 1e3 / n - (plant_ms if embedded and plant_ms is not None else 0.0)
    solve = [s for s in cycle_log.solve_s if math.isfinite(s)]
    gw_io, plant_io = getattr(gw.buses, "io_stats", dict)(), plant.bus_io

    def io_ms(io: dict) -> float | None:
        return io.get("io_s", 0.0) * 1e3 / n if io.get("batched_wires") else None

    return {
        "periods": periods,
        "gateway_ms": gw_ms,
        # the cycle's busy wall time is the gateway's alone when the plant runs in another process
        "gateway_busy_ms_mean": sched_stats.get("busy_ms_mean") if not embedded else None,
        "gateway_io_ms": io_ms(gw_io),
        "plant_io_ms": io_ms(plant_io),
        "gateway_ms_includes_plant": embedded and plant_ms is None,
        "gateway_controller_step_ms_mean": 1e3 * float(np.mean(solve)) if solve else None,
        "plant_ms": plant_ms,
        "gateway_syscalls_per_period": gw_io.get("syscalls", 0) / n if gw_io.get("batched_wires") else None,
        "plant_syscalls_per_period": plant_io.get("syscalls", 0) / n
        if plant_io.get("batched_wires")
        else None,
        "gateway_frames_per_period": (gw_io.get("frames_in", 0) + gw_io.get("frames_out", 0)) / n
        if gw_io.get("batched_wires")
        else None,
    }


class _TapProcess:
    """Context manager: the CAN trace of a run over real buses, written by a process of its own.

    The process (``_tap_main``, started with multiprocessing's "spawn") opens one extra bus per physical
    wire, so it sees both directions, and writes every frame with ``gateway_trace_recorder``; it runs at
    nice TAP_NICE, so on a shared CPU it takes only what the gateway and the plant leave. On SocketCAN
    it wakes every TAP_INTERVAL_S and drains what its sockets queued (``hil_gateway.can.batch_io``) into
    receive buffers enlarged to TAP_RCVBUF_BYTES. (A thread of the gateway's process, as before, cost a
    thread switch and a GIL hand-over per burst of frames: in one User-Mode Linux run 7 ms of the
    gateway's CPU a period, one cycle in nine late.) Entering waits until the sockets are open."""

    def __init__(self, can_cfg: Any, path: Path) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._ready, self._stop = ctx.Event(), ctx.Event()
        self._proc = ctx.Process(
            target=_tap_main, args=(can_cfg, str(path), self._ready, self._stop), name="hil-trace-tap"
        )

    def __enter__(self) -> _TapProcess:
        self._proc.start()
        t_end = time.monotonic() + TAP_START_TIMEOUT_S
        while not self._ready.wait(0.2):
            if not self._proc.is_alive():
                raise RuntimeError(
                    f"the CAN trace tap exited (code {self._proc.exitcode}) before opening its buses"
                )
            if time.monotonic() > t_end:
                self._proc.terminate()
                raise RuntimeError(f"the CAN trace tap did not start within {TAP_START_TIMEOUT_S:.0f} s")
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._proc.join(TAP_START_TIMEOUT_S)
        if self._proc.is_alive():
            self._proc.terminate()


def _tap_main(can_cfg: Any, path: str, ready: Any, stop: Any) -> None:
    """The trace tap process (see ``_TapProcess``)."""
    prepare_process()
    try:
        os.nice(TAP_NICE)
    except OSError:
        pass
    recorder = _recorder(Path(path), can_cfg)
    buses, notifiers, batches = [], [], []
    try:
        for (interface, channel), _names in can_cfg.physical_buses().items():
            bus = can.Bus(interface=interface, channel=channel)
            buses.append(bus)
            batch = batch_io_for(bus)
            if batch is None:
                notifiers.append(can.Notifier(bus, [recorder], timeout=0.05))
            else:
                batch.set_receive_buffer(TAP_RCVBUF_BYTES)
                batches.append(batch)
        ready.set()
        while not stop.wait(TAP_INTERVAL_S):
            _drain(batches, recorder)
        _drain(batches, recorder)  # what the sockets queued before the stop
        if batches:  # frames the kernel dropped between drains (a full receive queue): in the bus map
            drops = [socket_drops(b.sock) for b in batches]
            recorder.kernel_dropped = None if None in drops else sum(drops)
    finally:
        for n in notifiers:
            n.stop()
        for b in buses:
            b.shutdown()
        recorder.stop()


def _drain(batches: list[SocketcanBatch], listener: Any) -> None:
    for batch in batches:
        try:
            while (msg := batch.recv(0.0)) is not None:
                listener.on_message_received(msg)
        except can.CanError:  # the interface went down: the next wake-up tries again
            continue
