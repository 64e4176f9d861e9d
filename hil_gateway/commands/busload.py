"""``hil-gateway busload``: bus load per bus for a configuration (from the DBC and the cycle times)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

HELP = "bus load per CAN bus at the configured control rate and bitrate (worst-case bit stuffing)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", default=None, help="TOML file with a [can] table (default: shipped gateway.toml)"
    )
    parser.add_argument(
        "--control-period-ms",
        type=float,
        default=None,
        metavar="MS",
        help="control period, ms (default: the config's control_period_s)",
    )
    parser.add_argument("--limit-percent", type=float, default=50.0, help="exit 1 if a bus exceeds it (50)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of the table")


def run(args: argparse.Namespace) -> int:
    from hil_gateway.can.busload import compute_busload, format_busload
    from hil_gateway.can.config import ConfigError, load_can_config

    try:
        cfg = load_can_config(args.config)
        if args.control_period_ms is not None:
            cfg = dataclasses.replace(cfg, control_period_s=args.control_period_ms / 1000.0)
    except ConfigError as exc:
        print(f"hil-gateway busload: {exc}", file=sys.stderr)
        return 2
    loads = compute_busload(cfg)
    if args.json:
        out = [
            {"buses": list(b.names), "bitrate": b.bitrate, "bits_per_s": b.bits_per_s, "load": b.load}
            for b in loads
        ]
        print(json.dumps(out, indent=2))
    else:
        print(format_busload(loads, cfg))
    over = [b for b in loads if b.load * 100 > args.limit_percent]
    for b in over:
        print(
            f"bus {'+'.join(b.names)}: {b.load * 100:.1f} % exceeds {args.limit_percent:g} %", file=sys.stderr
        )
    return 1 if over else 0
