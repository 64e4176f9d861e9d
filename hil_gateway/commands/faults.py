"""``hil-gateway faults --out DIR``: the fault campaign (hil_gateway.hil.faults), one row per fault."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil_gateway.commands.common import options_from_args

HELP = "fault campaign: every fault of the matrix and a resume after each; DIR/faults.json and faults.md"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from hil_gateway.hil.faults import FAULT_NAMES

    parser.add_argument("--out", type=Path, required=True, help="output folder (faults.json, faults.md)")
    parser.add_argument(
        "--only", default=None, help=f"comma-separated rows to run (default: all of {', '.join(FAULT_NAMES)})"
    )
    parser.add_argument("--scenario", default="test1", help="scenario (default test1: the paper's Test 1)")
    parser.add_argument("--plant", default="ideal", help="plant profile: ideal (default), bitnaza or a .toml")
    parser.add_argument("--seed", type=int, default=0, help="seed of the plant's random models (default 0)")
    parser.add_argument(
        "--bus",
        default="virtual",
        metavar="IFACE",
        help="python-can interface: virtual (default: one process, lockstep) or socketcan (the plant in a "
        "second process; "
        "inside scripts/uml-run, with the emulator stop / kill rows)",
    )
    parser.add_argument("--channel", default="vcan0", help="with --bus socketcan: the channel (vcan0)")
    parser.add_argument("--fault-at-s", type=float, default=2.0, help="gateway time of each fault, s")
    parser.add_argument("--settle-s", type=float, default=5.0, help="error window after the resume, s")


def run(args: argparse.Namespace) -> int:
    import logging

    from hil_gateway.hil.faults import EXTRA_SOCKETCAN, FAULT_NAMES, CampaignOptions, run_campaign

    logging.getLogger("plant_emulator").setLevel(logging.ERROR)  # the faults' RPDO timeouts are expected

    names = tuple(FAULT_NAMES) + (EXTRA_SOCKETCAN if args.bus != "virtual" else ())
    if args.only:
        names = tuple(n.strip() for n in args.only.split(",") if n.strip())

    def progress(row: dict) -> None:
        err = row["max_error_after_resume_m"]
        print(
            f"{row['fault']:>16}: detected {row['detected']} ({row['detected_by'][:60]}), reaction "
            f"{row['reaction_s']} s, recovered {row['recovered']}, max error X {err['x']} Y {err['y']} m, "
            f"within bounds {row['within_bounds']}, lost: {row['lost']} [{row['wall_s']} s]",
            flush=True,
        )

    try:
        opts = options_from_args(CampaignOptions, args, faults=names, progress=progress)
        rows = run_campaign(opts)
    except (ValueError, RuntimeError, OSError) as exc:
        print(f"hil-gateway faults: {exc}", file=sys.stderr)
        return 2
    bad = [
        r.fault for r in rows if r.fault != "none" and not (r.detected and r.recovered and r.within_bounds)
    ]
    print(f"hil-gateway faults: {len(rows)} rows -> {args.out / 'faults.json'}, {args.out / 'faults.md'}")
    if bad:
        print(f"hil-gateway faults: not detected, not recovered or out of bounds: {', '.join(bad)}")
        return 1
    return 0
