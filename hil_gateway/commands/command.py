"""``hil-gateway command resume|stop``: the operator's tool for the gateway's command key.

Puts ``{"command": ...}`` on ``bitnaza/gateway/command`` with the attachment ``{"sender": NAME}``, then
waits for the gateway's status to log it (``commands.latest``: sender, command, outcome) and prints the
outcome. On the robot, run it with the operator's zenoh configuration (a TLS client of the router whose
certificate is ``operator.bitnaza``): the router lets nobody else put on the command key (README,
"Security model of the command path").
"""

from __future__ import annotations

import argparse
import getpass
import json
import socket
import sys
import threading
import time
from pathlib import Path

HELP = "operator tool: send resume / stop to the gateway over zenoh (with its sender) and print the outcome"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "command",
        choices=("resume", "stop"),
        help="resume: leave a safe stop; stop: bring the robot to a safe stop",
    )
    parser.add_argument("--zenoh-config", type=Path, default=None, help="zenoh config file (the operator's)")
    parser.add_argument("--connect", default=None, help="connect endpoint, e.g. tcp/127.0.0.1:7447")
    parser.add_argument(
        "--sender", default=None, help="the sender label put in the attachment (default: user@host)"
    )
    parser.add_argument("--wait-s", type=float, default=3.0, help="wait this long for the status, s")


def run(args: argparse.Namespace) -> int:
    import zenoh

    from hil_gateway.errors import ConfigError
    from hil_gateway.perception.zenoh_link import KEY_COMMAND, KEY_STATUS, load_config, sender_attachment

    sender = args.sender or f"{getpass.getuser()}@{socket.gethostname()}"
    try:
        conf = load_config(args.zenoh_config, listen=[], connect=[args.connect] if args.connect else None)
    except ConfigError as exc:
        print(f"hil-gateway command: {exc}", file=sys.stderr)
        return 2
    status: dict = {}
    fresh = threading.Event()

    def on_status(sample) -> None:
        try:
            status.update(json.loads(sample.payload.to_bytes()))
        except ValueError:
            return
        fresh.set()

    def count() -> int:
        return int(status.get("commands", {}).get("by_sender", {}).get(sender, 0))

    seen: dict = {}
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(KEY_STATUS, on_status)
        fresh.wait(args.wait_s)  # the gateway's status before: how many commands this sender has sent
        before = count()
        session.put(KEY_COMMAND, json.dumps({"command": args.command}), attachment=sender_attachment(sender))
        end = time.monotonic() + args.wait_s
        while time.monotonic() < end and not seen:
            fresh.clear()
            fresh.wait(max(0.0, end - time.monotonic()))
            if count() > before:
                mine = [e for e in status["commands"]["latest"] if e[1] == sender and e[2] == args.command]
                if mine:
                    seen.update(outcome=mine[-1][3], mode=status.get("mode"))
        sub.undeclare()
    if not seen:
        print(
            f"hil-gateway command: {args.command} sent as {sender!r}; "
            f"no status logged it within {args.wait_s} s"
        )
        return 1
    print(f"hil-gateway command: {args.command} from {sender!r}: {seen['outcome']} (mode {seen['mode']})")
    return 0 if seen["outcome"] in ("accepted", "done") else 1
