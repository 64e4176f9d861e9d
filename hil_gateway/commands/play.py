"""``hil-gateway play``: put a trace back on one or two buses with its original timing (like canplayer)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

import can

from hil_gateway.commands.common import (
    add_channel_arguments,
    add_progress_argument,
    add_renamed_argument,
    channel_specs,
    progress_enabled,
)
from hil_gateway.traces.play import Router, parse_id_filter, play
from hil_gateway.traces.progress import Progress
from hil_gateway.traces.tracefile import TraceError, check_readable, count_frames, read_trace

HELP = "play a CAN trace back onto a bus with its recorded timing (or faster), optionally filtered"


def _id_filter(text: str) -> set[int]:
    try:
        return parse_id_filter(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trace", help="trace file (.blf .asc .log .trc .csv ...; candump -l logs too)")
    add_channel_arguments(
        parser,
        metavar="[RECORDED=][IFACE:]CHANNEL[,key=value]",
        channel_help="target channel (required; repeat once for a second one); with RECORDED= only the "
        "frames recorded on that channel go there (e.g. --channel can0=vcan0 --channel can1=vcan1); "
        "without it, every frame",
    )
    parser.add_argument("--speed", type=float, default=1.0, help="time scale: 2 plays twice as fast (> 0)")
    parser.add_argument(
        "--no-timing",
        action="store_true",
        help="ignore timestamps: send back to back with --gap-s between frames",
    )
    add_renamed_argument(
        parser,
        "--gap-s",
        "--gap",
        type=float,
        default=0.0,
        metavar="S",
        help="with --no-timing: time between frames, s (default 0)",
    )
    parser.add_argument(
        "--id",
        dest="ids",
        action="append",
        type=_id_filter,
        help="only these CAN ids: 0x181,0x201-0x204 (repeatable)",
    )
    parser.add_argument(
        "--exclude-id",
        dest="exclude_ids",
        action="append",
        type=_id_filter,
        help="never these CAN ids (repeatable)",
    )
    parser.add_argument(
        "--device",
        dest="devices",
        action="append",
        help="only the frames of these devices (drive1..drive4, leg1.cyl1..leg4.cyl6, ins, gateway; "
        "wildcards: 'leg2.*'), ids from --config (repeatable)",
    )
    parser.add_argument("--config", help="gateway.toml whose [can] node ids --device uses (default: shipped)")
    add_progress_argument(parser, help="progress bar: auto draws it only on a terminal")


def make_filter(ids: list[set[int]] | None, exclude: list[set[int]] | None, device_keep=None):
    """Predicate keeping frames whose id is in ``ids`` (all when None), not in ``exclude``, and (when
    given) accepted by ``device_keep``."""
    keep_ids = set().union(*ids) if ids else None
    drop_ids = set().union(*exclude) if exclude else set()
    if keep_ids is None and not drop_ids and device_keep is None:
        return None

    def keep(msg: can.Message) -> bool:
        if keep_ids is not None and msg.arbitration_id not in keep_ids:
            return False
        if msg.arbitration_id in drop_ids:
            return False
        return device_keep is None or device_keep(msg)

    return keep


def run(args: argparse.Namespace) -> int:
    if args.speed <= 0:
        print(f"play: --speed must be > 0, got {args.speed}", file=sys.stderr)
        return 2
    try:
        specs = channel_specs(args)
    except ValueError as exc:
        print(f"play: {exc}", file=sys.stderr)
        return 2
    if not specs:
        print("play: say where to play: --channel CHANNEL (up to two)", file=sys.stderr)
        return 2
    if len(specs) > 2:
        print("play: at most two target buses", file=sys.stderr)
        return 2
    if sum(1 for spec in specs if spec.recorded is None) > 1:
        print(
            "play: with two target buses, say which recorded channel goes where (RECORDED=...)",
            file=sys.stderr,
        )
        return 2
    try:
        check_readable(args.trace)
    except TraceError as exc:
        print(f"play: {exc}", file=sys.stderr)
        return 2
    device_keep = None
    if args.devices:
        from hil_gateway.can.config import ConfigError, load_can_config
        from hil_gateway.traces.play import DeviceOfFrame, device_filter

        try:
            device_keep = device_filter(args.devices, DeviceOfFrame(load_can_config(args.config)))
        except ConfigError as exc:
            print(f"play: {exc}", file=sys.stderr)
            return 2
    enabled = progress_enabled(args)
    buses: list[can.BusABC] = []
    try:
        for spec in specs:
            try:
                buses.append(spec.open())
            except (can.CanError, OSError, ValueError) as exc:
                print(f"play: cannot open bus {spec}: {exc}", file=sys.stderr)
                return 1
        router = Router([(spec.recorded, bus) for spec, bus in zip(specs, buses, strict=True)])
        progress = Progress(None, label="frames", enabled=enabled)
        if progress.enabled:
            progress.total = count_frames(args.trace)
        stop = threading.Event()
        previous = {}
        if threading.current_thread() is threading.main_thread():
            previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            stats = play(
                read_trace(args.trace),
                router,
                speed=args.speed,
                keep=make_filter(args.ids, args.exclude_ids, device_keep),
                timing=not args.no_timing,
                gap_s=args.gap_s,
                progress=progress,
                should_stop=stop.is_set,
            )
        except TraceError as exc:
            print(f"\nplay: {exc}", file=sys.stderr)
            return 1
        finally:
            progress.close()
            for s, handler in previous.items():
                signal.signal(s, handler)
        print(
            f"played {stats.sent} frames in {stats.duration_s:.3f} s "
            f"(filtered {stats.filtered}, unrouted {stats.unrouted}, error frames {stats.not_sendable}, "
            f"latest send {stats.late_max_s * 1e3:.2f} ms after its deadline)",
            file=sys.stderr,
        )
        for reason, n in stats.send_errors.items():
            print(f"play: {n} frames refused by the bus: {reason}", file=sys.stderr)
        return 1 if stats.send_errors else 0
    finally:
        for bus in buses:
            bus.shutdown()
