"""``hil-gateway decode``: every frame of a trace through our DBC/codec into physical signals (CSV, PNG)."""

from __future__ import annotations

import argparse
import pathlib
import sys

from hil_gateway.commands.common import add_progress_argument, progress_enabled
from hil_gateway.traces.progress import Progress
from hil_gateway.traces.tracefile import TraceError, check_readable, count_frames, read_trace

HELP = "decode a CAN trace (.blf .asc .log/candump -l .trc .csv) into physical signals; list bad frames"
DEFAULT_MAX_UNKNOWN_PERCENT = 1.0  # more frames than this that fit no bus of the mapping: exit 1


def _channel_pair(text: str) -> tuple[str, str]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"{text!r}: expected RECORDED_CHANNEL=BUS, e.g. vcan0=drive")
    ch, bus = text.split("=", 1)
    if not ch or not bus:
        raise argparse.ArgumentTypeError(f"{text!r}: expected RECORDED_CHANNEL=BUS, e.g. vcan0=drive")
    return ch, bus


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "trace", help="trace file; candump -l logs (.log) and python-can can.logger files too"
    )
    parser.add_argument(
        "-o",
        "--output",
        help="signals file: .csv (long format: one row per signal per message) or .mcap (one topic "
        "/can/BUS/DEVICE/KIND per message kind, JSON, for Foxglove)",
    )
    parser.add_argument(
        "--bad",
        help="bad-frames CSV (default: <output stem>.bad.csv next to the output; without -o: stderr list)",
    )
    parser.add_argument("--config", help="gateway.toml whose [can] section names buses, node ids, scaling")
    parser.add_argument(
        "--channel-map",
        action="append",
        type=_channel_pair,
        default=[],
        metavar="CHANNEL=BUS",
        help="which configured bus a recorded channel is (default: the trace's bus map, TRACE.buses.json; "
        "without one, by the configured channel names); overrides the map for that channel",
    )
    parser.add_argument(
        "--no-bus-map",
        action="store_true",
        help="ignore the trace's bus map (guess the buses from the configured channel names)",
    )
    parser.add_argument(
        "--max-unknown-percent",
        type=float,
        default=DEFAULT_MAX_UNKNOWN_PERCENT,
        metavar="P",
        help="frames whose id is unknown on their bus (or whose channel is no bus) are a sign of a wrong "
        "mapping: decode warns at any, and exits 1 when they are more than P %% of the trace "
        f"(default {DEFAULT_MAX_UNKNOWN_PERCENT:g})",
    )
    parser.add_argument(
        "--default-bus", help="bus for channels nothing else matches (default: the first bus)"
    )
    parser.add_argument(
        "--plot",
        action="append",
        default=[],
        metavar="SIGNAL",
        help="draw this signal into a PNG: SIGNAL or DEVICE.SIGNAL, wildcards allowed "
        "(wheel_speed_radps, drive1.torque_nm, 'leg2.cyl*.position_m', ins.vel_north_mps); repeatable",
    )
    parser.add_argument("--plot-dir", default=None, help="folder for the PNGs (default: next to the output)")
    parser.add_argument("--strict", action="store_true", help="exit 1 when the trace has any bad frame")
    add_progress_argument(parser)


def _setup(args: argparse.Namespace):
    """(codec, channel map, description of the mapping) for the trace, from its bus map or the options."""
    from hil_gateway.can.codec import Codec
    from hil_gateway.can.config import load_can_config
    from hil_gateway.traces.busmap import describe, sidecar_path
    from hil_gateway.traces.decode import trace_buses

    check_readable(args.trace)
    tb = trace_buses(
        args.trace, load_can_config(args.config), not args.no_bus_map, args.channel_map, args.default_bus
    )
    if tb.bus_map is None:
        why = "ignored (--no-bus-map)" if args.no_bus_map else "none with the trace"
        return Codec(tb.can_cfg), tb.channel_map, f"bus map: {why}; channels matched by the configured names"
    side = sidecar_path(args.trace)
    where = side.name if side.is_file() else "inside the trace"
    return Codec(tb.can_cfg), tb.channel_map, f"bus map ({where}): {describe(tb.bus_map)}"


def run(args: argparse.Namespace) -> int:
    from hil_gateway.can.config import ConfigError
    from hil_gateway.traces.decode import TraceDecoder, decode_trace, mismatch_share, plot_series
    from hil_gateway.traces.mcap_writer import McapSignalWriter

    try:
        codec, channel_map, mapping = _setup(args)
    except (TraceError, ConfigError, ValueError, OSError) as exc:
        print(f"decode: {exc}", file=sys.stderr)
        return 2
    out = pathlib.Path(args.output) if args.output else None
    bad_path = pathlib.Path(args.bad) if args.bad else (out.with_suffix(".bad.csv") if out else None)
    plot_dir = pathlib.Path(args.plot_dir) if args.plot_dir else (out.parent if out else pathlib.Path("."))
    enabled = progress_enabled(args)
    progress = Progress(None, label="frames", enabled=enabled)
    decoder = TraceDecoder(codec, channel_map)
    to_mcap = out is not None and out.suffix.lower() == ".mcap"
    try:
        mcap_out = McapSignalWriter(out) if to_mcap else None
        sig_file = open(out, "w", newline="") if out and not to_mcap else None  # noqa: SIM115
        bad_file = open(bad_path, "w", newline="") if bad_path else None  # noqa: SIM115
    except OSError as exc:
        print(f"decode: {exc}", file=sys.stderr)
        return 2
    try:
        if progress.enabled:
            progress.total = count_frames(args.trace)
        marks: dict[str, float] = {}
        series = decode_trace(
            read_trace(args.trace),
            decoder,
            sig_file,
            bad_file if bad_file is not None else sys.stderr,
            plot_patterns=args.plot,
            progress=progress,
            messages_out=mcap_out,
            marks=marks,
        )
    except TraceError as exc:
        progress.close()
        print(f"decode: {exc}", file=sys.stderr)
        return 1
    finally:
        for f in (sig_file, bad_file, mcap_out):
            if f is not None:
                f.close()
    progress.close()
    st = decoder.stats
    print(mapping)
    print(
        f"{st.frames} frames: {st.decoded} messages decoded, {st.pending} fast-packet pieces, "
        f"{sum(st.bad.values())} bad, {sum(st.ignored.values())} ignored"
    )
    for kind, n in sorted(st.per_kind.items()):
        print(f"  {kind:18s} {n}")
    for reason, n in sorted(st.bad.items()):
        print(f"  bad: {reason:28s} {n}")
    for reason, n in sorted(st.ignored.items()):
        print(f"  ignored: {reason:24s} {n}")
    if out:
        print(f"signals -> {out}")
    if bad_path:
        print(f"bad frames -> {bad_path}")
    unmatched = [p for p, lines in series.items() if not lines]
    if args.plot:
        for path in plot_series(series, plot_dir, mission_start_s=marks.get("mission_start_s")):
            print(f"plot -> {path}")
    for pattern in unmatched:
        print(
            f"decode: --plot {pattern}: no numeric signal in the trace matches (SIGNAL or DEVICE.SIGNAL, "
            "e.g. torque_nm, drive1.velocity_radps; see the signals CSV for the names): no plot",
            file=sys.stderr,
        )
    n_mismatch, share = mismatch_share(st)
    if n_mismatch:
        print(
            f"decode: warning: {n_mismatch} of {st.frames} frames ({share:.1f} %) do not fit the bus mapping "
            "(unknown id on their bus, or a channel of no bus): wrong --config or --channel-map?",
            file=sys.stderr,
        )
        if share > args.max_unknown_percent:
            print(
                f"decode: more than {args.max_unknown_percent:g} % of the frames do not fit "
                "(--max-unknown-percent): failing",
                file=sys.stderr,
            )
            return 1
    if args.strict and st.bad:
        return 1
    if unmatched:
        return 1
    return 0
