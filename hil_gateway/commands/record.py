"""``hil-gateway record``: record every frame of one or two buses into a trace file."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

import can

from hil_gateway.commands.common import bus_spec_arg
from hil_gateway.traces.busspec import BusSpec
from hil_gateway.traces.record import TraceRecorder, record

HELP = "record every frame of one or two CAN buses into a trace (.blf .asc .log .trc .csv ...)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--bus",
        action="append",
        type=bus_spec_arg(),
        metavar="[IFACE:]CHANNEL",
        help="bus to record (repeat once for a second bus); default interface socketcan, e.g. can0, "
        "socketcan:can1, virtual:bench0, pcan:PCAN_USBBUS1,bitrate=1000000",
    )
    parser.add_argument(
        "--config",
        help="instead of --bus: record every bus configured in this gateway.toml ([can.buses.*], each once)",
    )
    parser.add_argument("-o", "--output", required=True, help="trace file; its extension picks the format")
    parser.add_argument(
        "--max-bytes",
        type=int,
        default=0,
        help="rotate the file when it reaches this size, bytes (0: never)",
    )
    parser.add_argument("--duration", type=float, default=None, help="stop after this long, s")
    parser.add_argument("--count", type=int, default=None, help="stop after about this many frames")


def _config_buses(path: str) -> list[BusSpec]:
    """One BusSpec per distinct configured wire (interface + channel)."""
    from hil_gateway.can.config import load_can_config

    cfg = load_can_config(path)
    specs = []
    for _key, names in cfg.physical_buses().items():
        b = cfg.buses[names[0]]
        options = dict(b.kwargs)
        if b.interface != "socketcan":
            options.setdefault("bitrate", b.bitrate)
        specs.append(BusSpec(interface=b.interface, channel=str(b.channel), options=options))
    return specs


def run(args: argparse.Namespace) -> int:
    if args.config and args.bus:
        print("record: give either --bus or --config, not both", file=sys.stderr)
        return 2
    if args.config:
        from hil_gateway.can.config import ConfigError

        try:
            args.bus = _config_buses(args.config)
        except ConfigError as exc:
            print(f"record: {exc}", file=sys.stderr)
            return 2
    if not args.bus:
        print(
            "record: say which bus to record: --bus CHANNEL (up to two) or --config gateway.toml",
            file=sys.stderr,
        )
        return 2
    if len(args.bus) > 2:
        print("record: at most two buses", file=sys.stderr)
        return 2
    try:
        recorder = TraceRecorder(args.output, max_bytes=args.max_bytes)
    except (ValueError, OSError) as exc:
        print(f"record: {exc}", file=sys.stderr)
        return 2
    buses: list[can.BusABC] = []
    try:
        for spec in args.bus:
            try:
                buses.append(spec.open())
            except (can.CanError, OSError, ValueError) as exc:
                print(f"record: cannot open bus {spec}: {exc}", file=sys.stderr)
                recorder.stop()
                return 1
        stop = threading.Event()
        previous = {}
        if threading.current_thread() is threading.main_thread():
            previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        names = " + ".join(str(s) for s in args.bus)
        print(f"recording {names} into {args.output} (Ctrl-C to stop)", file=sys.stderr)
        try:
            n = record(buses, recorder, stop, duration_s=args.duration, max_frames=args.count)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
        rotated = f", rotated {recorder.rollover_count} times" if recorder.rollover_count else ""
        print(f"recorded {n} frames into {args.output}{rotated}", file=sys.stderr)
        return 0
    finally:
        for bus in buses:
            bus.shutdown()
