"""Helpers shared by the command modules (argparse types and the like)."""

from __future__ import annotations

import argparse

from hil_gateway.traces.busspec import BusSpec, parse_bus_spec


def bus_spec_arg(allow_routing: bool = False):
    """An argparse ``type=`` turning a ValueError into a clean usage error."""

    def convert(text: str) -> BusSpec:
        try:
            return parse_bus_spec(text, allow_routing=allow_routing)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert
