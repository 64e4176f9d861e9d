"""``hil-gateway run --config gateway.toml``: the gateway service on the configured buses and zenoh."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from contextlib import ExitStack
from pathlib import Path

from hil_gateway.commands.common import add_duration_argument

HELP = "run the gateway service (MPC over CAN, obstacle events and status over zenoh) until SIGINT/SIGTERM"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None, help="gateway.toml (default: the shipped one)")
    parser.add_argument("--scenario", default=None, help="override [service] scenario (name or file)")
    parser.add_argument(
        "--clock", choices=("realtime", "lockstep"), default=None, help="override [service] clock"
    )
    parser.add_argument(
        "--bus",
        default=None,
        metavar="IFACE",
        help="put every bus on this python-can interface (e.g. socketcan)",
    )
    parser.add_argument("--channel", default=None, help="with --bus: the channel for every bus (e.g. vcan0)")
    add_duration_argument(parser, help="shut down after this mission time, s (default: run until stopped)")
    parser.add_argument(
        "--no-zenoh", action="store_true", help="run without zenoh (no perception, no status)"
    )
    parser.add_argument(
        "--zenoh-connect", default=None, help="override the zenoh connect endpoint (tcp/IP:PORT)"
    )
    parser.add_argument(
        "--zenoh-listen", default=None, help="override the zenoh listen endpoint (tcp/IP:PORT)"
    )
    parser.add_argument("--summary", type=Path, default=None, help="write a JSON summary of the run here")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="write the run's telemetry here: DIR/telemetry.mcap (Foxglove) and DIR/telemetry.csv "
        "(PlotJuggler), one record per cycle (default: none)",
    )


def run(args: argparse.Namespace) -> int:

    from hil_gateway.can.buses import with_interface
    from hil_gateway.config import load_gateway_config
    from hil_gateway.errors import ConfigError
    from hil_gateway.perception.zenoh_link import ZenohConfigError
    from hil_gateway.rt import RtError, apply_rt, freeze_gc
    from hil_gateway.service.commissioning import CommissioningError, commission
    from hil_gateway.service.runner import make_scheduler, open_service, serve
    from hil_gateway.traces.telemetry import Telemetry
    from hil_gateway.world.scenario import load_scenario

    try:
        gw_cfg = load_gateway_config(args.config)  # gateway.toml, read once
        can_cfg, cfg, rt_cfg = gw_cfg.can, gw_cfg.service, gw_cfg.rt
        if args.scenario:
            cfg = dataclasses.replace(cfg, scenario=args.scenario)
        if args.clock:
            cfg = dataclasses.replace(cfg, clock=args.clock)
        if args.bus:
            can_cfg = with_interface(can_cfg, args.bus, args.channel)
        scenario = load_scenario(cfg.scenario)
    except (ConfigError, ValueError) as exc:
        print(f"hil-gateway run: {exc}", file=sys.stderr)
        return 2
    with ExitStack() as stack:
        try:
            gw = open_service(
                stack,
                cfg,
                can_cfg,
                scenario,
                zenoh_config_path=gw_cfg.zenoh_config_path(),
                zenoh_listen=[args.zenoh_listen] if args.zenoh_listen else None,
                zenoh_connect=[args.zenoh_connect] if args.zenoh_connect else None,
                use_zenoh=not args.no_zenoh,
            )
        except ZenohConfigError as exc:
            print(f"hil-gateway run: {exc}", file=sys.stderr)
            return 2
        except (OSError, ValueError) as exc:
            buses = ", ".join(f"{n}={b.interface}:{b.channel}" for n, b in can_cfg.buses.items())
            print(f"hil-gateway run: cannot open the CAN buses ({buses}) or zenoh: {exc}", file=sys.stderr)
            return 2
        if cfg.commissioning.enabled:  # identity, PDO mapping, heartbeat, mode by SDO, before NMT start
            try:
                reports = commission(can_cfg, cfg.commissioning, gw.buses, gw.pump, gw.apply_frame)
            except CommissioningError as exc:
                print(f"hil-gateway run: commissioning failed, not starting: {exc}", file=sys.stderr)
                return 2
            for r in reports:
                print(f"hil-gateway run: commissioned {r.line()}", flush=True)
        if args.out is not None:  # the cycle records -> MCAP + wide CSV, written off the control thread
            try:
                telemetry = Telemetry(args.out, scenario)
            except OSError as exc:
                print(f"hil-gateway run: cannot write the telemetry into {args.out}: {exc}", file=sys.stderr)
                return 2
            stack.callback(telemetry.close)
            gw.add_hook(telemetry)
        # real-time knobs of the control thread, each reported; fatal only with [rt] required = true
        try:
            for line in apply_rt(rt_cfg).lines():
                print(f"hil-gateway run: rt: {line}", flush=True)
        except RtError as exc:
            print(f"hil-gateway run: {exc}", file=sys.stderr)
            return 2
        sched = make_scheduler(cfg, can_cfg.control_period_s)
        if rt_cfg.freeze_gc:  # start-up objects (controller, codec, DBC) into the permanent generation
            print(f"hil-gateway run: rt: {freeze_gc().line()}", flush=True)
        print(
            f"hil-gateway run: scenario {scenario.name}, period {can_cfg.control_period_s * 1e3:.0f} ms, "
            f"clock {cfg.clock}; SIGINT/SIGTERM stops, "
            + ("SIGUSR1 or " if cfg.sigusr1_resume else "")
            + '\'{"command": "resume"}\' on bitnaza/gateway/command resumes after a safe stop',
            flush=True,
        )
        duration = args.duration_s

        def done(g) -> bool:
            return duration is not None and g.mission_t_s >= duration

        code, summary = serve(gw, sched, done=done, summary_path=args.summary)
        print(
            f"hil-gateway run: stopped ({summary['exit']}) after {summary.get('loop_cycles')} cycles, "
            f"mode {summary.get('mode')}, safe stops {summary.get('safe_stops')}, "
            f"deadline misses {summary.get('deadline_misses')}, "
            f"frame errors {sum(summary.get('frame_errors', {}).values())}",
            flush=True,
        )
    return code
