"""Helpers shared by the command modules (argparse types and the like)."""

from __future__ import annotations

import argparse

from hil_gateway.traces.busspec import BusSpec, parse_bus_spec
from plant_emulator.profile import DEFAULT_PLANT_PROFILE


def bus_spec_arg(allow_routing: bool = False):
    """An argparse ``type=`` turning a ValueError into a clean usage error."""

    def convert(text: str) -> BusSpec:
        try:
            return parse_bus_spec(text, allow_routing=allow_routing)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def add_plant_arguments(parser: argparse.ArgumentParser) -> None:
    """``--plant`` and ``--seed`` (the plant profile and the seed of its random models), as every command
    that runs a plant has them."""
    parser.add_argument(
        "--plant",
        default=DEFAULT_PLANT_PROFILE,
        help=f"plant profile: ideal, bitnaza or a .toml file (default {DEFAULT_PLANT_PROFILE})",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the plant's random models (default 0)")
