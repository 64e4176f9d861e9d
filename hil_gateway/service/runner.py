"""Assemble and run the service: config -> codec, buses, zenoh, controller, gateway; the loop; signals;
the last line of defence (``serve``: an unexpected exception stops and disables the drives, the summary is
still written, the exit status says so)."""

from __future__ import annotations

import json
import math
import signal
import sys
import time
import traceback
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil_gateway.can.buses import CanBuses
from hil_gateway.can.cia402 import Controlword
from hil_gateway.can.codec import Codec
from hil_gateway.can.config import CanConfig
from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.controller import EventMpcController
from hil_gateway.model.params import load_robot_params
from hil_gateway.perception.zenoh_link import GatewayZenoh, load_config
from hil_gateway.service.config import ServiceConfig
from hil_gateway.service.gateway import Gateway
from hil_gateway.service.ros2 import Ros2Publisher
from hil_gateway.service.scheduler import LockstepScheduler, RealtimeScheduler
from hil_gateway.service.supervisor import Mode
from hil_gateway.world.scenario import Scenario


def make_controller(
    scenario: Scenario, params: Any, period_s: float, preset: str | None = None
) -> EventMpcController:
    """The scenario's controller preset (No.1 / No.2) with the MPC sample time = the control period."""
    cfg = ControllerConfig.preset(preset or scenario.controller, dt_s=period_s)
    return EventMpcController(cfg, params, scenario)


def make_scheduler(cfg: ServiceConfig, period_s: float) -> RealtimeScheduler | LockstepScheduler:
    return LockstepScheduler(period_s) if cfg.clock == "lockstep" else RealtimeScheduler(period_s)


@dataclass
class LoopResult:
    cycles: int
    reason: str  # "shutdown", "max_cycles", "done"


def run_loop(
    gw: Gateway,
    scheduler: RealtimeScheduler | LockstepScheduler,
    done: Callable[[Gateway], bool] | None = None,
    max_cycles: int | None = None,
) -> LoopResult:
    """Run cycles until shutdown completes (after ``done`` or a signal set ``shutdown_requested``).

    Each cycle runs on the scheduler's tick (its clock, lateness and deadline-miss count); whatever
    watches the cycles is a gateway hook (``Gateway.add_hook``); ``done(gw)`` is asked after each cycle.
    """
    n = 0
    while True:
        tick = scheduler.wait_next()
        mode = gw.cycle(tick)
        n += 1
        if mode is Mode.SHUTDOWN and gw.shutdown_done:
            return LoopResult(n, "shutdown")
        if not gw.shutdown_requested and done is not None and done(gw):
            gw.shutdown_requested = True
        if max_cycles is not None and n >= max_cycles:
            return LoopResult(n, "max_cycles")


EMERGENCY_CYCLES = 6  # periods of emergency RPDOs: half quick stop, then disable voltage
EXIT_EXCEPTION = 1  # exit status of ``hil-gateway run`` after an unexpected exception in the loop


def _emergency_period(gw: Gateway, cw: int) -> int:
    """One emergency period: every node's RPDO (zero torque; cylinders: measured position) with ``cw``,
    then SYNC on every bus; each frame guarded (errors["emergency"]). Returns the RPDOs sent."""
    codec, buses, cc = gw.codec, gw.buses, gw.can_cfg
    frames: list[tuple[str, Callable[[], Any]]] = []
    for w in range(1, 5):
        node = codec.drive_node(w)
        frames.append((cc.drives.bus, lambda n=node: codec.encode_drive_command(n, cw, 0.0)))
    pos = gw.feedback.cyl_pos_m
    for leg in range(1, 5):
        for c in range(1, 7):
            p = float(pos[leg - 1, c - 1])
            if math.isfinite(p):  # a cylinder whose position is unknown gets no target
                node = codec.cylinder_node(leg, c)
                frames.append((cc.cylinders.bus, lambda n=node, p=p: codec.encode_cylinder_command(n, cw, p)))
    frames += [(b, codec.encode_sync) for b in cc.sync_buses()]
    sent = 0
    for bus, make in frames:
        try:
            sent += buses.send(bus, make())
        except Exception:  # noqa: BLE001 - the emergency path must run to its end
            gw.feedback.errors["emergency"] += 1
    return sent - len(cc.sync_buses())


def emergency_stop(gw: Gateway, cycles: int = EMERGENCY_CYCLES) -> int:
    """Stop the drives without the control loop (it just failed): for ``cycles`` control periods every
    node's RPDO with zero torque and controlword QUICK STOP (CiA 402 transition 11: the drive brakes on its
    own quick-stop ramp), in the second half DISABLE VOLTAGE (transitions 9 / 12: no torque at all), each
    period ending with a SYNC that makes them take effect. Every step is guarded and counted
    (``gw.feedback.errors["emergency"]``): this works on a gateway in any state. Returns the RPDOs sent."""
    sent = 0
    gw.master.want_enabled = False
    for k in range(cycles):
        cw = Controlword.QUICK_STOP if k < (cycles + 1) // 2 else Controlword.DISABLE_VOLTAGE
        sent += _emergency_period(gw, cw)
        end = time.perf_counter() + (0.05 if gw.lockstep else gw.period_s)
        try:
            gw.pump()
            while (left := end - time.perf_counter()) > 0:  # the answers: the master learns the states
                item = gw.buses.recv(timeout_s=left)
                if item is None and gw.lockstep:
                    break
                if item is not None:
                    gw.apply_frame(*item)
        except Exception:  # noqa: BLE001
            gw.feedback.errors["emergency"] += 1
    return sent


def _summary(gw: Gateway, scheduler: Any, extra: dict[str, Any]) -> dict[str, Any]:
    """The run summary: the status message, the scheduler's figures, ``extra``; never raises."""
    out: dict[str, Any] = {}
    try:
        out.update(gw.status())
    except Exception as exc:  # noqa: BLE001 - a broken gateway still gets a summary
        out["status_error"] = f"{type(exc).__name__}: {exc}"[:500]
    try:
        out["skipped_periods"] = scheduler.skipped_periods
        out.update(scheduler.stats.summary())
    except Exception:  # noqa: BLE001
        pass
    out.update(extra)
    return out


def serve(
    gw: Gateway,
    scheduler: RealtimeScheduler | LockstepScheduler,
    done: Callable[[Gateway], bool] | None = None,
    summary_path: Path | None = None,
    max_cycles: int | None = None,
) -> tuple[int, dict[str, Any]]:
    """``run_loop`` under the signal handlers and the last line of defence; returns (exit status, summary).

    On an unexpected exception in the loop: ``emergency_stop`` (zero torque, quick stop, disable), the
    traceback on stderr and in the summary, exit status EXIT_EXCEPTION. The summary (JSON) is written to
    ``summary_path`` in every case.
    """
    code, extra = 0, {}
    try:
        with SignalHandlers(gw):
            res = run_loop(gw, scheduler, done=done, max_cycles=max_cycles)
        extra = {"exit": res.reason, "loop_cycles": res.cycles}
    except (Exception, KeyboardInterrupt) as exc:
        tb = traceback.format_exc()
        print(
            f"hil-gateway run: unexpected {type(exc).__name__} in the loop; stopping the drives\n{tb}",
            file=sys.stderr,
            flush=True,
        )
        frames = emergency_stop(gw)
        code = EXIT_EXCEPTION
        extra = {
            "exit": "exception",
            "error": f"{type(exc).__name__}: {exc}"[:500],
            "traceback": tb.splitlines()[-30:],
            "emergency_rpdos": frames,
            "drives_disabled": bool(gw.master.all_disabled),
        }
    summary = _summary(gw, scheduler, extra)
    summary.setdefault("loop_cycles", summary.get("cycle"))
    if summary_path is not None:
        try:
            summary_path.write_text(json.dumps(summary, indent=2, default=_json_default))
        except OSError as exc:
            print(f"hil-gateway run: cannot write the summary {summary_path}: {exc}", file=sys.stderr)
    return code, summary


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


class SignalHandlers:
    """SIGINT/SIGTERM -> brake to rest and disable; SIGUSR1 -> resume only with ``[service]
    sigusr1_resume = true`` (a signal carries no identity). Restores the old handlers on exit."""

    def __init__(self, gw: Gateway) -> None:
        self.gw = gw
        self._old: dict[int, Any] = {}

    def __enter__(self) -> SignalHandlers:
        def stop(signum: int, frame: Any) -> None:
            self.gw.shutdown_requested = True

        def resume(signum: int, frame: Any) -> None:
            self.gw.resume_requested = True

        handlers = [(signal.SIGINT, stop), (signal.SIGTERM, stop)]
        if self.gw.cfg.sigusr1_resume:
            handlers.append((signal.SIGUSR1, resume))
        for sig, fn in handlers:
            self._old[sig] = signal.signal(sig, fn)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def open_service(
    stack: ExitStack,
    cfg: ServiceConfig,
    can_cfg: CanConfig,
    scenario: Scenario,
    zenoh_config_path: Path | None = None,
    zenoh_listen: list[str] | None = None,
    zenoh_connect: list[str] | None = None,
    use_zenoh: bool = True,
    pump: Callable[[], None] | None = None,
    controller: Any = None,
) -> Gateway:
    """Open buses and zenoh (closed by ``stack``) and build the gateway."""
    params = load_robot_params()
    codec = Codec(can_cfg)
    buses = CanBuses(can_cfg, threads=pump is None)  # lockstep: the pumped plant's frames are read in order
    stack.callback(buses.shutdown)
    z = None
    if use_zenoh:
        z = GatewayZenoh.open(
            load_config(
                zenoh_config_path or cfg.zenoh_config_path(), listen=zenoh_listen, connect=zenoh_connect
            ),
            ros2=cfg.ros2,
        )
        stack.callback(z.close)
    if controller is None:
        controller = make_controller(scenario, params, can_cfg.control_period_s)
    warm_up = getattr(controller, "warm_up", None)
    if warm_up is not None:  # the first calls' cost paid here, not in the first running cycle
        warm_up(scenario.initial_state)
    perception_clock = None
    if cfg.clock == "realtime":
        perception_clock = lambda tick: time.time()  # noqa: E731 - stamps are Unix time on the robot
    hooks = []  # the ROS 2 view when the link declared its publishers ([zenoh] ros2)
    if z is not None and z.ros2_enabled:
        hooks.append(Ros2Publisher(z, cfg.ros2, scenario.path, cfg.perception.hold_s))
    return Gateway(cfg, can_cfg, codec, buses, controller, scenario, params, z, perception_clock, pump, hooks)
