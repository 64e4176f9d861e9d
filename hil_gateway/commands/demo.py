"""``hil-gateway demo --scenario test4 --out DIR``: gateway + emulator + perception over CAN and zenoh."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil_gateway.commands.common import add_duration_argument, add_plant_arguments, options_from_args
from hil_gateway.rt import HARNESS_FIFO_PRIORITY

HELP = "end-to-end HIL run: gateway service + plant emulator + perception stand-in; report into --out"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="test4", help="shipped scenario name or a scenario file")
    parser.add_argument(
        "--out", type=Path, required=True, help="output folder (metrics.json, plots, CAN trace)"
    )
    parser.add_argument(
        "--bus",
        default="virtual",
        metavar="IFACE",
        help="python-can interface: virtual (default: one process, no root) or e.g. socketcan (gateway "
        "and plant as two processes)",
    )
    parser.add_argument("--channel", default=None, help="with --bus socketcan: the channel, e.g. vcan0")
    parser.add_argument(
        "--clock",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep (default: gateway and plant advance together, as fast as the CPU allows) or "
        "realtime (wall-clock control period)",
    )
    add_duration_argument(parser, help="mission time to run, s (default: the scenario's)")
    parser.add_argument(
        "--perception-latency-s",
        type=float,
        default=0.1,
        metavar="S",
        help="delay of the perception stand-in's obstacle events, s (default 0.1)",
    )
    parser.add_argument(
        "--perception-range-m",
        type=float,
        default=None,
        metavar="M",
        help="the stand-in reports an obstacle once it is this close, m (default: the scenario's)",
    )
    parser.add_argument(
        "--no-plots", action="store_true", help="skip the PNG plots (metrics and traces only)"
    )
    parser.add_argument(
        "--no-trace",
        action="store_true",
        help="skip the CAN trace and the obstacle-event log (the input of replay-check): over SocketCAN a "
        "low-priority process of its own reads and writes every frame, CPU the gateway and plant share in "
        "User-Mode Linux",
    )
    parser.add_argument(
        "--no-telemetry",
        action="store_true",
        help="skip telemetry.mcap (Foxglove) and telemetry.csv (PlotJuggler)",
    )
    parser.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="also connect the gateway's zenoh peer to ENDPOINT (repeatable), e.g. tcp/127.0.0.1:7447 of a "
        "zenoh-bridge-ros2dds to see the run as ROS 2 topics",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=HARNESS_FIFO_PRIORITY,
        metavar="N",
        help=f"with --clock realtime: SCHED_FIFO priority 1..99 of the gateway's control thread (default "
        f"{HARNESS_FIFO_PRIORITY}; the robot's deploy/gateway.toml [rt] gives 80; the plant side keeps "
        "the normal policy; 0: SCHED_OTHER). Needs root or CAP_SYS_NICE; without, the run goes on and "
        "metrics.json 'rt' says so",
    )
    add_plant_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from hil_gateway.hil.demo import DemoOptions, run_demo
    from hil_gateway.world.scenario import ScenarioError

    opts = options_from_args(
        DemoOptions,
        args,
        plots=not args.no_plots,
        trace=not args.no_trace,
        telemetry=not args.no_telemetry,
        zenoh_connect=list(args.zenoh_connect),
        rt_priority=args.rt_priority or None,
    )
    try:
        res = run_demo(opts)
    except (ScenarioError, ValueError, RuntimeError, OSError) as exc:
        print(f"hil-gateway demo: {exc}", file=sys.stderr)
        return 2
    m = res.metrics
    print(
        f"demo {m['scenario']} ({m['bus']}, {m['clock']}): completed={m['completed']} cycles={m['cycles']} "
        f"max|e| X {m['max_abs_error_x_m']:.3f} m, Y {m['max_abs_error_y_m']:.3f} m, "
        f"yaw {m['max_abs_error_yaw_deg']:.2f} deg; gamma active {m['gamma_active_s']:.2f} s; "
        f"collisions {m['collisions']}, safe stops {m['safe_stops']}, frame errors {m['frame_errors']}, "
        f"deadline misses {m['deadline_misses']}; solve p50 {m['solve_ms_median']:.2f} ms; "
        f"wall {m['wall_s']:.1f} s -> {args.out}"
    )
    return 0 if m["completed"] and m["collisions"] == 0 else 1
