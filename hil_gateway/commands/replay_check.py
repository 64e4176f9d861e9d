"""``hil-gateway replay-check``: re-run the controller on a trace; compare with the recorded commands."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from hil_gateway.commands.common import add_progress_argument, progress_enabled
from hil_gateway.traces.progress import Progress
from hil_gateway.traces.tracefile import TraceError, check_readable, count_frames, read_trace

HELP = "re-run the controller offline on a recorded trace's feedback; exit 1 if its commands differ"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trace", help="trace of a gateway run (e.g. DIR/can_trace.log of hil-gateway demo)")
    parser.add_argument(
        "--scenario", help="scenario of the run (default: 'scenario' in metrics.json next to the trace)"
    )
    parser.add_argument("--config", help="gateway.toml of the run (default: the shipped one)")
    parser.add_argument(
        "--clock",
        choices=("auto", "lockstep", "realtime"),
        default="auto",
        help="the run's clock (auto: 'clock' of metrics.json next to the trace, else [service] clock)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="change a controller option for the replay, e.g. --set r_u=2.0 (repeatable)",
    )
    parser.add_argument(
        "--tol-torque",
        type=float,
        default=None,
        help="largest accepted torque difference, N m (default: 1.5 steps of 1 per mille of rated torque)",
    )
    parser.add_argument(
        "--tol-position",
        type=float,
        default=None,
        help="largest accepted cylinder position difference, m (default: 1.5 position increments)",
    )
    parser.add_argument(
        "--events",
        default=None,
        help="obstacle events the run accepted (JSON lines; default: obstacle_events.jsonl beside the trace)",
    )
    parser.add_argument(
        "--no-events",
        action="store_true",
        help="replay without the recorded obstacle events (as if perception saw nothing)",
    )
    parser.add_argument("--max-cycles", type=int, default=None, help="replay only the first N cycles")
    parser.add_argument("--json", dest="json_out", help="also write the per-signal result as JSON here")
    add_progress_argument(parser)


def _run_info(trace: pathlib.Path) -> dict:
    meta = trace.parent / "metrics.json"
    if meta.is_file():
        try:
            return json.loads(meta.read_text())
        except (OSError, ValueError):
            return {}
    return {}


def _events_path(args: argparse.Namespace, trace: pathlib.Path) -> pathlib.Path | None:
    """The obstacle events file to replay: --events (must exist), else the one next to the trace, if any."""
    from hil_gateway.traces.obstacle_log import EVENTS_NAME

    if args.no_events:
        if args.events:
            raise ValueError("--events and --no-events exclude each other")
        return None
    if args.events:
        path = pathlib.Path(args.events)
        if not path.is_file():
            raise ValueError(f"--events {path}: no such file")
        return path
    path = trace.parent / EVENTS_NAME
    return path if path.is_file() else None


def run(args: argparse.Namespace) -> int:
    from hil_gateway.can.config import ConfigError, load_can_config
    from hil_gateway.service.config import ServiceConfigError, load_service_config
    from hil_gateway.traces.decode import trace_buses
    from hil_gateway.traces.obstacle_log import ReplayPerception, read_obstacle_events
    from hil_gateway.traces.replay_check import (
        RecordTally,
        ReplayBuses,
        ReplayResult,
        Tolerances,
        build_gateway,
        default_tolerances,
        last_running_cycle,
        parse_overrides,
        replay,
        split_cycles,
        summarize,
    )
    from hil_gateway.world.scenario import ScenarioError, load_scenario

    trace = pathlib.Path(args.trace)
    try:
        check_readable(trace)
        info = _run_info(trace)
        scenario_name = args.scenario or info.get("scenario")
        if not scenario_name:
            raise ValueError("which scenario was run? give --scenario (no metrics.json next to the trace)")
        tb = trace_buses(trace, load_can_config(args.config))  # the buses as recorded, docs/traces.md
        can_cfg = tb.can_cfg
        service_cfg = load_service_config(args.config)
        clock = args.clock if args.clock != "auto" else info.get("clock", service_cfg.clock)
        scenario = load_scenario(scenario_name)
        overrides = parse_overrides(args.overrides)
        events_path = _events_path(args, trace)
        perception = ReplayPerception(read_obstacle_events(events_path)) if events_path else None
        buses = ReplayBuses()
        gw, codec, desc = build_gateway(service_cfg, can_cfg, scenario, overrides, buses, clock, perception)
        tally = RecordTally()
        gw.add_hook(tally)
    except (TraceError, ConfigError, ServiceConfigError, ScenarioError, ValueError, OSError) as exc:
        print(f"replay-check: {exc}", file=sys.stderr)
        return 2
    enabled = progress_enabled(args)
    sync_bus = can_cfg.sync_buses()[0]
    progress = Progress(None, label="frames", enabled=enabled)
    from hil_gateway.can.codec import Codec

    try:
        if progress.enabled:
            progress.total = count_frames(trace)
        cycles = split_cycles(read_trace(trace), Codec(can_cfg), tb.channel_map, sync_bus, progress)
    except TraceError as exc:
        progress.close()
        print(f"replay-check: {exc}", file=sys.stderr)
        return 2
    progress.close()
    if not cycles:
        print(
            f"replay-check: no SYNC on bus {sync_bus!r} in {trace.name}: not a gateway run?", file=sys.stderr
        )
        return 2
    n_recorded = len(cycles)
    last = last_running_cycle(cycles)
    if last is None:
        print(f"replay-check: the gateway in {trace.name} never reported mode running", file=sys.stderr)
        return 2
    cycles = cycles[: last + 1]
    if args.max_cycles is not None:
        cycles = cycles[: args.max_cycles]
    period = can_cfg.control_period_s
    progress = Progress(len(cycles), label="cycles", enabled=enabled)
    diffs = replay(cycles, gw, buses, codec, clock == "lockstep", period, progress, perception)
    progress.close()
    result = ReplayResult(cycles=len(cycles), diffs=diffs, controller=desc)
    if n_recorded > len(cycles):
        result.warnings.append(
            f"{n_recorded - len(cycles)} recorded cycles after the last 'running' one (shutdown) not compared"
        )
    accepted = int(info.get("obstacle_events_accepted") or 0)
    if perception is None and accepted:
        result.warnings.append(
            f"the run accepted {accepted} obstacle events over zenoh; they are not in the CAN trace and "
            "no events file is replayed, so the replay runs without them"
        )
    if perception is not None:
        if accepted and perception.total != accepted:
            result.warnings.append(
                f"the events file has {perception.total} events, metrics.json says {accepted} were accepted"
            )
    tol = default_tolerances(can_cfg)
    tol = Tolerances(
        torque_nm=tol.torque_nm if args.tol_torque is None else args.tol_torque,
        position_m=tol.position_m if args.tol_position is None else args.tol_position,
    )
    lines, failed = summarize(result, tol)
    print(f"scenario {scenario.name}, clock {clock}, trace {trace}")
    if perception is not None:
        print(
            f"obstacle events: {events_path} ({perception.fed} fed in the replayed cycles, "
            f"{tally.obstacles_accepted} accepted by the replayed gateway, "
            f"rejected {dict(tally.obstacle_rejects)})"
        )
    else:
        print("obstacle events: none replayed")
    print(
        f"tolerances: torque {tol.torque_nm:g} N m, cylinder position {tol.position_m:g} m, "
        "Gamma/mode/behaviour exact"
    )
    for line in lines:
        print(line)
    if args.json_out:
        payload = {
            "cycles": result.cycles,
            "controller": result.controller,
            "failed": failed,
            "obstacle_events": {
                "file": str(events_path) if events_path else None,
                "fed": perception.fed if perception is not None else 0,
                "accepted": tally.obstacles_accepted,
                "rejected": dict(tally.obstacle_rejects),
            },
            "signals": {
                n: {
                    "max_abs": d.max_abs,
                    "mismatches": d.mismatches,
                    "compared": d.compared,
                    "missing": d.missing,
                }
                for n, d in sorted(diffs.items())
            },
        }
        pathlib.Path(args.json_out).write_text(json.dumps(payload, indent=1))
    if failed:
        print(
            "replay-check: the replayed commands differ from the recorded ones beyond tolerance",
            file=sys.stderr,
        )
        return 1
    print("replay-check: the replayed commands match the recorded ones")
    return 0
