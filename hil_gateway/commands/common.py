"""Helpers shared by the command modules (argparse types and the like)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Any, TypeVar

import can

from hil_gateway.traces.busspec import DEFAULT_INTERFACE, BusSpec, parse_bus_spec
from plant_emulator.profile import DEFAULT_PLANT_PROFILE

T = TypeVar("T")


def options_from_args(cls: type[T], args: argparse.Namespace, **values: Any) -> T:
    """The options dataclass ``cls`` of a command from its parsed command line: every field of ``cls``
    that is an option of the same name (an attribute of ``args``) takes its value; ``values`` give the
    others (options spelled differently, derived values) and win over ``args``."""
    from_args = {
        f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if f.init and hasattr(args, f.name)
    }
    return cls(**{**from_args, **values})


def _channel_spec_arg(text: str) -> str:
    """An argparse ``type=`` checking a ``--channel`` value's syntax (a clean usage error); the value
    stays text, as the interface of ``--bus`` applies after parsing."""
    try:
        parse_bus_spec(text, allow_routing=True)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def deprecation(old: str, new: str) -> None:
    """One warning line on stderr for a deprecated option spelling that still works."""
    print(f"warning: {old} is deprecated, use {new}", file=sys.stderr)


class _DeprecatedStore(argparse.Action):
    """Store like the new option, after a deprecation warning (for a hidden old spelling)."""

    def __init__(self, option_strings, dest, new_name: str = "", **kwargs):
        self.new_name = new_name
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        deprecation(str(option_string), self.new_name)
        setattr(namespace, self.dest, values)


def add_renamed_argument(parser: argparse.ArgumentParser, new: str, old: str, **kwargs) -> None:
    """Option ``new`` and its hidden, deprecated old spelling ``old`` (still accepted, with a warning);
    both set the same ``dest``."""
    parser.add_argument(new, **kwargs)
    dest = new.lstrip("-").replace("-", "_")
    hidden = {k: v for k, v in kwargs.items() if k in ("type", "default", "choices", "dest")}
    hidden.setdefault("dest", dest)
    parser.add_argument(old, action=_DeprecatedStore, new_name=new, help=argparse.SUPPRESS, **hidden)


def add_duration_argument(parser: argparse.ArgumentParser, help: str, default: float | None = None) -> None:
    """``--duration-s`` (seconds, the one spelling of a duration on every command) and its hidden,
    deprecated alias ``--duration``; both set ``args.duration_s``."""
    add_renamed_argument(
        parser, "--duration-s", "--duration", type=float, default=default, metavar="S", help=help
    )


class _InterfaceOrLegacyChannel(argparse.Action):
    """``--bus`` of ``record`` / ``play``: a python-can interface name (as on every other command); any
    other value is the old spelling of ``--channel`` (``--bus can0``, ``--bus virtual:x``): it is kept,
    with a deprecation warning, and appended to the channels. Unambiguous as long as no channel is named
    like a python-can interface (``socketcan``, ``virtual``, ``pcan``, ...)."""

    def __call__(self, parser, namespace, values, option_string=None):
        text = str(values).strip()
        if text in can.VALID_INTERFACES:
            setattr(namespace, self.dest, text)
            return
        try:
            parse_bus_spec(text, allow_routing=True)
        except ValueError as exc:
            raise argparse.ArgumentError(self, str(exc)) from None
        deprecation(f"--bus {text} (a channel)", f"--channel {text}; --bus is the python-can interface")
        channels = getattr(namespace, "channel", None) or []
        namespace.channel = [*channels, text]


def add_channel_arguments(parser: argparse.ArgumentParser, channel_help: str, metavar: str) -> None:
    """``--bus IFACE`` and repeatable ``--channel SPEC`` for the trace commands (``record``, ``play``);
    resolve them with :func:`channel_specs`."""
    parser.add_argument(
        "--bus",
        action=_InterfaceOrLegacyChannel,
        default=None,
        metavar="IFACE",
        help="python-can interface of every --channel without an IFACE: prefix (default "
        f"{DEFAULT_INTERFACE}; socketcan, virtual, pcan, ...). The old spelling --bus CHANNEL still works "
        "(deprecated)",
    )
    parser.add_argument(
        "--channel", action="append", type=_channel_spec_arg, default=None, metavar=metavar, help=channel_help
    )


def channel_specs(args: argparse.Namespace) -> list[BusSpec]:
    """The ``--channel`` values as bus specifications, on ``--bus`` where they name no interface.
    Raises ValueError with the reason."""
    interface = args.bus or DEFAULT_INTERFACE
    return [
        parse_bus_spec(text, allow_routing=True, default_interface=interface) for text in args.channel or []
    ]


def add_plant_arguments(parser: argparse.ArgumentParser) -> None:
    """``--plant`` and ``--seed`` (the plant profile and the seed of its random models), as every command
    that runs a plant has them."""
    parser.add_argument(
        "--plant",
        default=DEFAULT_PLANT_PROFILE,
        help=f"plant profile: ideal, bitnaza or a .toml file (default {DEFAULT_PLANT_PROFILE})",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the plant's random models (default 0)")


#: ``--progress`` choice -> ``Progress(enabled=...)`` (None: only on a terminal)
PROGRESS_CHOICES = {"auto": None, "always": True, "never": False}


def add_progress_argument(
    parser: argparse.ArgumentParser, help: str = "progress bar on stderr: auto draws it only on a terminal"
) -> None:
    """``--progress auto|always|never``; ``progress_enabled(args)`` reads it."""
    parser.add_argument("--progress", choices=tuple(PROGRESS_CHOICES), default="auto", help=help)


def progress_enabled(args: argparse.Namespace) -> bool | None:
    """``Progress(enabled=...)`` for the ``--progress`` option."""
    return PROGRESS_CHOICES[args.progress]
