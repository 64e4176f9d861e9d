"""``hil-gateway record``: record every frame of one or two buses into a trace file, with its bus map."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

import can

from hil_gateway.commands.common import add_channel_arguments, add_duration_argument, channel_specs
from hil_gateway.traces.busmap import BusMap, Wire, dbc_files_of, gateway_sent_ids, wires_of_config
from hil_gateway.traces.busspec import BusSpec
from hil_gateway.traces.record import RecordLimits, TraceRecorder, record, record_socketcan
from hil_gateway.traces.socketcan_rx import SocketcanReader

HELP = "record every frame of one or two CAN buses into a trace (.blf .asc .log .trc .csv ...)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_channel_arguments(
        parser,
        metavar="[BUS=][IFACE:]CHANNEL[,key=value]",
        channel_help="channel to record (repeat once for a second one), e.g. can0, drive=vcan0, "
        "virtual:bench0, pcan:PCAN_USBBUS1,bitrate=1000000. BUS= names the configured bus it is (for "
        "the trace's bus map; default: the bus whose configured channel it is)",
    )
    parser.add_argument(
        "--config",
        help="gateway.toml: without --channel, record every bus configured there ([can.buses.*], each wire "
        "once); its bus names, node ids and DBC files go into the bus map (default: the shipped one)",
    )
    parser.add_argument("-o", "--output", required=True, help="trace file; its extension picks the format")
    parser.add_argument(
        "--max-bytes",
        type=int,
        default=0,
        help="rotate the file when it reaches this size, bytes (0: never)",
    )
    parser.add_argument(
        "--rcvbuf",
        type=int,
        default=None,
        metavar="BYTES",
        help="socketcan: receive buffer to ask the kernel for, bytes (as candump -r; default: the system's)",
    )
    add_duration_argument(parser, help="stop after this long, s (default: at Ctrl-C / SIGTERM)")
    parser.add_argument(
        "--count", type=int, default=None, metavar="N", help="stop after about this many frames"
    )


def _config_buses(cfg) -> list[BusSpec]:
    """One BusSpec per distinct configured wire (interface + channel), named by its first bus."""
    specs = []
    for _key, names in cfg.physical_buses().items():
        b = cfg.buses[names[0]]
        options = dict(b.kwargs)
        if b.interface != "socketcan":
            options.setdefault("bitrate", b.bitrate)
        specs.append(
            BusSpec(interface=b.interface, channel=str(b.channel), options=options, recorded=names[0])
        )
    return specs


def bus_map_for(specs: list[BusSpec], cfg, from_config: bool) -> tuple[BusMap, list[str]]:
    """The trace's bus map for the recorded specs, and warnings for channels no configured bus names."""
    if from_config:
        return BusMap(wires=tuple(wires_of_config(cfg))), []
    wires, warnings = [], []
    for spec in specs:
        if spec.recorded is not None:
            if spec.recorded not in cfg.buses:
                raise ValueError(
                    f"--channel {spec}: no configured bus {spec.recorded!r} "
                    f"(configured: {', '.join(cfg.buses)})"
                )
            names = list(cfg.aliases(spec.recorded))
        else:
            names = [n for n, b in cfg.buses.items() if str(b.channel) == spec.channel]
            if not names:
                warnings.append(
                    f"channel {spec.channel} is no configured bus: the trace's bus map leaves it unnamed "
                    f"(name it: --channel BUS={spec.interface}:{spec.channel}, "
                    f"BUS one of {', '.join(cfg.buses)})"
                )
        dbc = tuple(dict.fromkeys(f for n in names for f in dbc_files_of(cfg, n)))
        wires.append(Wire(None, tuple(names), dbc, spec.interface, spec.channel))
    return BusMap(wires=tuple(wires)), warnings


def run(args: argparse.Namespace) -> int:
    from hil_gateway.can.buses import with_interface
    from hil_gateway.can.config import ConfigError, load_can_config

    try:
        cfg = load_can_config(args.config)
    except ConfigError as exc:
        print(f"record: {exc}", file=sys.stderr)
        return 2
    from_config = not args.channel
    if from_config and args.config is None:
        print(
            "record: say which bus to record: --channel CHANNEL (up to two) or --config gateway.toml",
            file=sys.stderr,
        )
        return 2
    try:
        if from_config and args.bus:  # every configured bus, moved to the interface of --bus
            cfg = with_interface(cfg, args.bus, None, prefix=None)
        specs = _config_buses(cfg) if from_config else channel_specs(args)
    except ValueError as exc:
        print(f"record: {exc}", file=sys.stderr)
        return 2
    if len(specs) > 2:
        print("record: at most two buses", file=sys.stderr)
        return 2
    try:
        bus_map, warnings = bus_map_for(specs, cfg, from_config)
        recorder = TraceRecorder(
            args.output, max_bytes=args.max_bytes, bus_map=bus_map, sent_ids=gateway_sent_ids(cfg)
        )
    except (ValueError, OSError) as exc:
        print(f"record: {exc}", file=sys.stderr)
        return 2
    for w in warnings:
        print(f"record: warning: {w}", file=sys.stderr)
    raw = all(spec.interface == "socketcan" and not spec.options for spec in specs)
    buses: list[can.BusABC] = []
    reader: SocketcanReader | None = None
    try:
        try:
            if raw:
                reader = SocketcanReader([spec.channel for spec in specs], rcvbuf_bytes=args.rcvbuf)
            else:
                for spec in specs:
                    buses.append(spec.open())
        except (can.CanError, OSError, ValueError) as exc:
            print(f"record: cannot open bus {' + '.join(str(s) for s in specs)}: {exc}", file=sys.stderr)
            recorder.stop()
            return 1
        stop = threading.Event()
        previous = {}
        if threading.current_thread() is threading.main_thread():
            previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        names = " + ".join(str(s) for s in specs)
        print(f"recording {names} into {args.output} (Ctrl-C to stop)", file=sys.stderr)
        try:
            limits = RecordLimits(duration_s=args.duration_s, max_frames=args.count)
            if reader is not None:
                n = record_socketcan(reader, recorder, stop, limits)
            else:
                n = record(buses, recorder, stop, limits)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
        rotated = f", rotated {recorder.rollover_count} times" if recorder.rollover_count else ""
        if reader is None:
            drops = "kernel drops: not known on this interface (SO_RXQ_OVFL is socketcan only)"
        else:
            drops = f"kernel dropped {reader.total_dropped} frames (SO_RXQ_OVFL)"
        print(f"recorded {n} frames into {args.output}{rotated}; {drops}", file=sys.stderr)
        if reader is not None and reader.total_dropped:
            per = ", ".join(f"{ch} {k}" for ch, k in reader.dropped.items())
            print(
                f"record: {reader.total_dropped} frames were lost before the recorder read them ({per}): "
                "the trace is incomplete (a larger --rcvbuf, or less load on this machine)",
                file=sys.stderr,
            )
            return 1
        return 0
    finally:
        if reader is not None:
            reader.close()
        for bus in buses:
            bus.shutdown()
