"""The command lines as a user meets them: ``--version``, a help text for every command and option (the
argparse parsers walked), one name per concept (``--duration-s``, ``--bus`` = interface, ``--channel``),
and the deprecated old spellings still working."""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import can
import pytest

from hil_gateway import __version__
from hil_gateway.cli import COMMANDS, build_parser, main
from hil_gateway.commands import plant_side
from hil_gateway.commands.common import channel_specs, options_from_args
from hil_gateway.hil.faults import FAULT_NAMES, CampaignOptions
from hil_gateway.traces.record import TraceRecorder
from plant_emulator import cli as emulator_cli

ROOT = Path(__file__).resolve().parents[2]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def _all_parsers() -> dict[str, argparse.ArgumentParser]:
    """Every user-facing parser: the hil-gateway and plant-emulator sub-commands, the demo's plant side."""
    out = {f"hil-gateway {n}": p for n, p in _subparsers(build_parser()).items()}
    out.update({f"plant-emulator {n}": p for n, p in _subparsers(emulator_cli.build_parser()).items()})
    side = argparse.ArgumentParser(prog=plant_side.PROG)
    plant_side.add_arguments(side)
    out[plant_side.PROG] = side
    return out


def _options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]


def test_version_is_the_package_version(capsys):
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert __version__ == project["version"]
    for entry, prog in ((main, "hil-gateway"), (emulator_cli.main, "plant-emulator")):
        with pytest.raises(SystemExit) as exc:
            entry(["--version"])
        assert exc.value.code == 0
        assert capsys.readouterr().out.strip() == f"{prog} {__version__}"


@pytest.mark.parametrize("entry", [main, emulator_cli.main], ids=["hil-gateway", "plant-emulator"])
def test_top_level_help_is_for_users(entry, capsys):
    with pytest.raises(SystemExit) as exc:
        entry(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "BITNAZA" in out and "--version" in out
    assert "``" not in out and "developer" not in out and "add_arguments" not in out


def test_every_command_has_a_help_line():
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    helps = {c.dest: c.help for c in sub._choices_actions}
    assert set(helps) == set(COMMANDS)
    assert all(h and len(h) > 10 for h in helps.values()), helps


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_sub_command_help_exits_0(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: hil-gateway {name}")


def test_every_option_of_every_parser_has_a_help_text():
    missing = []
    for prog, parser in _all_parsers().items():
        visible_dests = {a.dest for a in _options(parser) if a.help != argparse.SUPPRESS}
        for action in _options(parser):
            name = "/".join(action.option_strings) or action.dest
            if action.help == argparse.SUPPRESS:  # a hidden deprecated spelling: the new one is shown
                if action.dest not in visible_dests:
                    missing.append(f"{prog} {name} (hidden, no visible option for {action.dest})")
            elif not action.help or len(action.help.strip()) < 5:
                missing.append(f"{prog} {name}")
    assert not missing, "options without a help text:\n" + "\n".join(missing)


def test_one_name_per_concept_across_commands():
    for prog, parser in _all_parsers().items():
        for action in _options(parser):
            visible = action.help != argparse.SUPPRESS
            for opt in action.option_strings:
                if visible and "duration" in opt:
                    assert opt == "--duration-s", f"{prog}: {opt}"
                if visible and opt == "--bus":
                    assert "interface" in action.help, f"{prog}: --bus is the python-can interface"
                if visible and opt in ("--duration", "--gap", "--zenoh-timeout", "--rpdo-timeout"):
                    pytest.fail(f"{prog}: {opt} is shown; times are options ending in -s")


@pytest.mark.parametrize(
    ("argv", "dest", "value"),
    [
        (["sim", "--scenario", "test1", "--out", "o", "--duration", "1.5"], "duration_s", 1.5),
        (["sweep", "--duration", "2"], "duration_s", 2.0),
        (["demo", "--out", "o", "--duration", "3"], "duration_s", 3.0),
        (["run", "--duration", "4"], "duration_s", 4.0),
        (["record", "-o", "x.log", "--duration", "5"], "duration_s", 5.0),
        (["check", "--config", "g.toml", "--zenoh-timeout", "6"], "zenoh_timeout_s", 6.0),
        (["play", "t.log", "--channel", "vcan0", "--gap", "0.5"], "gap_s", 0.5),
    ],
)
def test_deprecated_spellings_still_work_with_a_warning(argv, dest, value, capsys):
    args = build_parser().parse_args(argv)
    assert getattr(args, dest) == value
    assert "deprecated" in capsys.readouterr().err
    new = [a.replace("--duration", "--duration-s") if a == "--duration" else a for a in argv]
    new = [{"--zenoh-timeout": "--zenoh-timeout-s", "--gap": "--gap-s"}.get(a, a) for a in new]
    assert getattr(build_parser().parse_args(new), dest) == value
    assert "deprecated" not in capsys.readouterr().err


def test_plant_emulator_deprecated_duration(capsys):
    parser = emulator_cli.build_parser()
    assert parser.parse_args(["run", "--duration", "0.5", "--rpdo-timeout", "0.2"]).duration_s == 0.5
    assert capsys.readouterr().err.count("deprecated") == 2
    args = parser.parse_args(["run", "--duration-s", "0.5", "--rpdo-timeout-s", "0.2"])
    assert (args.duration_s, args.rpdo_timeout_s) == (0.5, 0.2)


def test_bus_is_the_interface_and_channel_the_channel_on_the_trace_commands(capsys):
    parser = build_parser()
    args = parser.parse_args(
        ["record", "-o", "x.log", "--bus", "virtual", "--channel", "a", "--channel", "b"]
    )
    assert [(s.interface, s.channel) for s in channel_specs(args)] == [("virtual", "a"), ("virtual", "b")]
    assert "deprecated" not in capsys.readouterr().err
    # an IFACE: prefix on a channel wins over --bus; without --bus the interface is socketcan
    args = parser.parse_args(["play", "t.log", "--bus", "virtual", "--channel", "can0=socketcan:vcan1"])
    assert [(s.recorded, s.interface, s.channel) for s in channel_specs(args)] == [
        ("can0", "socketcan", "vcan1")
    ]
    args = parser.parse_args(["record", "-o", "x.log", "--channel", "drive=can0"])
    assert [(s.recorded, s.interface, s.channel) for s in channel_specs(args)] == [
        ("drive", "socketcan", "can0")
    ]


def test_old_bus_channel_spelling_is_a_deprecated_channel(capsys):
    parser = build_parser()
    args = parser.parse_args(["record", "-o", "x.log", "--bus", "can0", "--bus", "leg=virtual:bench1"])
    specs = channel_specs(args)
    assert [(s.recorded, s.interface, s.channel) for s in specs] == [
        (None, "socketcan", "can0"),
        ("leg", "virtual", "bench1"),
    ]
    err = capsys.readouterr().err
    assert err.count("deprecated") == 2 and "--channel can0" in err
    # a bad old-style value is a usage error, as a bad --channel is
    for bad in (["--bus", "nosuchiface:x"], ["--channel", "nosuchiface:x"]):
        with pytest.raises(SystemExit) as exc:
            parser.parse_args(["record", "-o", "x.log", *bad])
        assert exc.value.code == 2
        assert "unknown python-can interface" in capsys.readouterr().err


def test_play_with_the_new_spelling_sends_every_frame(tmp_path):
    path = tmp_path / "t.log"
    with TraceRecorder(path) as rec:
        for k in range(5):
            rec.on_message_received(
                can.Message(arbitration_id=0x100 + k, data=[k], timestamp=1.0 + 0.001 * k)
            )
    rx = can.Bus(interface="virtual", channel="cli_help_play")
    try:
        argv = ["play", str(path), "--bus", "virtual", "--channel", "cli_help_play", "--no-timing"]
        assert main([*argv, "--progress", "never"]) == 0
        got = []
        while (m := rx.recv(timeout=0.3)) is not None:
            got.append(m.arbitration_id)
    finally:
        rx.shutdown()
    assert got == [0x100 + k for k in range(5)]


def test_play_without_a_channel_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "t.log"
    path.write_text("(1.0) can0 100#00\n")
    assert main(["play", str(path), "--bus", "virtual"]) == 2
    assert "--channel" in capsys.readouterr().err


def test_options_from_args_takes_the_options_of_the_same_name_and_the_given_values():
    args = build_parser().parse_args(["faults", "--out", "o", "--plant", "bitnaza", "--fault-at-s", "1.5"])
    opts = options_from_args(CampaignOptions, args, faults=FAULT_NAMES[:1], seed=7)
    assert opts.out == Path("o") and opts.plant == "bitnaza" and opts.fault_at_s == 1.5
    assert opts.faults == FAULT_NAMES[:1] and opts.seed == 7  # the given values win over --seed's default
    assert opts.tail_s == CampaignOptions().tail_s  # no such option: the dataclass default
