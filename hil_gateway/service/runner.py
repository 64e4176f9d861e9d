"""Assemble and run the service: config -> codec, buses, zenoh, controller, gateway; the loop; signals."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil_gateway.can.buses import CanBuses
from hil_gateway.can.codec import Codec
from hil_gateway.can.config import CanConfig
from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.controller import EventMpcController
from hil_gateway.model.params import load_robot_params
from hil_gateway.perception.zenoh_link import GatewayZenoh, load_config
from hil_gateway.service.config import ServiceConfig
from hil_gateway.service.gateway import Gateway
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
    buses = CanBuses(can_cfg)
    stack.callback(buses.shutdown)
    z = None
    if use_zenoh:
        z = GatewayZenoh.open(
            load_config(
                zenoh_config_path or cfg.zenoh_config_path(), listen=zenoh_listen, connect=zenoh_connect
            )
        )
        stack.callback(z.close)
    if controller is None:
        controller = make_controller(scenario, params, can_cfg.control_period_s)
    perception_clock = None
    if cfg.clock == "realtime":
        perception_clock = lambda tick: time.time()  # noqa: E731 - stamps are Unix time on the robot
    return Gateway(cfg, can_cfg, codec, buses, controller, scenario, params, z, perception_clock, pump)
