"""``hil-gateway`` command line (developer note): one sub-command per module, each exposing ``add_arguments``
and ``run``; the user-facing texts are DESCRIPTION, EPILOG and each module's HELP.

A command module provides::

    HELP = "one line"
    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run(args: argparse.Namespace) -> int: ...
"""

from __future__ import annotations

import argparse
import importlib
import sys

from hil_gateway import __version__
from hil_gateway.rt import prepare_process

DESCRIPTION = (
    "HIL gateway of the BITNAZA four wheel-leg robot: the event-based MPC service over CAN and zenoh, "
    "its plant emulator demo, and CAN trace tools (record, play, decode, replay-check)."
)
EPILOG = (
    "Run 'hil-gateway COMMAND --help' for the options of a command. "
    "Times are in seconds (options ending in -s)."
)

# sub-command name -> module implementing it (command modules keep their heavy imports inside run())
COMMANDS: dict[str, str] = {
    "record": "hil_gateway.commands.record",
    "play": "hil_gateway.commands.play",
    "decode": "hil_gateway.commands.decode",
    "replay-check": "hil_gateway.commands.replay_check",
    "check": "hil_gateway.commands.check",
    "busload": "hil_gateway.commands.busload",
    "run": "hil_gateway.commands.run",
    "demo": "hil_gateway.commands.demo",
    "sim": "hil_gateway.commands.sim",
    "bench": "hil_gateway.commands.bench",
    "sweep": "hil_gateway.commands.sweep",
    "faults": "hil_gateway.commands.faults",
    "command": "hil_gateway.commands.command",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil-gateway", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", title="commands")
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    prepare_process()  # every sub-command: one BLAS thread, a heap that keeps its memory (hil_gateway.rt)
    args = build_parser().parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
