"""``hil-gateway check --config gateway.toml``: is this machine ready to run the service?

The checks (configuration, DBC files, buses, zenoh, bus load) are in ``hil_gateway/preflight.py``.
Exit status 0 when nothing failed (warnings allowed), 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil_gateway.commands.common import add_renamed_argument

HELP = "check that config, DBC files, CAN buses (up, bitrate) and zenoh are ready for the service"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="gateway.toml to check")
    parser.add_argument("--dbc-dir", help="folder of the DBC files (default: the shipped dbc/)")
    add_renamed_argument(
        parser,
        "--zenoh-timeout-s",
        "--zenoh-timeout",
        type=float,
        default=3.0,
        metavar="S",
        help="zenoh session/connect timeout, s (default 3)",
    )
    parser.add_argument(
        "--skip",
        action="append",
        choices=("dbc", "buses", "zenoh", "busload"),
        default=[],
        help="leave a check out (repeatable)",
    )
    parser.add_argument("--quiet", action="store_true", help="print only warnings and failures")


def run(args: argparse.Namespace) -> int:
    from hil_gateway.preflight import run_checks
    from hil_gateway.resources import dbc_dir

    folder = Path(args.dbc_dir) if args.dbc_dir else dbc_dir()
    report, table = run_checks(Path(args.config), folder, args.zenoh_timeout_s, set(args.skip))
    for f in report.findings:
        if not args.quiet or f.level != "ok":
            print(f.line())
    if table and not args.quiet:
        print()
        print(table)
    if report.failed:
        n = len(report.failures())
        print(f"\ncheck: {n} failure{'s' if n != 1 else ''}", file=sys.stderr)
        return 1
    print("\ncheck: ready")
    return 0
