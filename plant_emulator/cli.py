"""``plant-emulator`` command line (developer note; the user-facing texts are DESCRIPTION and the helps).

``plant-emulator run --config gateway.toml --scenario test4 [--bus socketcan --channel vcan0
[--leg-channel vcan1]] [--clock realtime|lockstep] [--duration-s S] [--start scenario|rest]
[--plant PROFILE|FILE] [--seed N]``

The ``[can]`` table of the config names buses, node ids and scaling; the optional ``[emulator]`` table the
emulator's own options (docs/plant-emulator.md). Command-line options override both.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

from hil_gateway import __version__
from hil_gateway.can.buses import CanBuses, with_interface
from hil_gateway.can.config import CanConfig, ConfigError, load_can_config
from hil_gateway.model.params import RobotParams, RobotParamsError, load_robot_params
from hil_gateway.rt import prepare_process
from hil_gateway.world.scenario import Scenario, ScenarioError, load_scenario
from plant_emulator.clock import CLOCK_MODES
from plant_emulator.config import EmulatorConfig, EmulatorConfigError, load_emulator_config
from plant_emulator.emulator import Emulator, check_consistency
from plant_emulator.profile import DEFAULT_PLANT_PROFILE, PlantProfile, PlantProfileError, load_plant_profile

log = logging.getLogger("plant_emulator")

DESCRIPTION = (
    "Plant emulator of the BITNAZA four wheel-leg robot: its 28 CANopen actuator nodes (drives, "
    "cylinders) and the SPAN GNSS/INS on CAN, driven by a physics model, for the hil-gateway service."
)


class _DeprecatedStore(argparse.Action):
    """A hidden old option spelling: stores like the new one, after a warning on stderr."""

    def __init__(self, option_strings, dest, new_name: str = "", **kwargs):
        self.new_name = new_name
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"warning: {option_string} is deprecated, use {self.new_name}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def _renamed(parser: argparse.ArgumentParser, new: str, old: str, help: str) -> None:
    """Float option ``new`` (seconds) and its hidden, deprecated spelling ``old``."""
    dest = new.lstrip("-").replace("-", "_")
    parser.add_argument(new, type=float, default=None, metavar="S", help=help)
    kw = {"dest": dest, "type": float, "default": None, "help": argparse.SUPPRESS}
    parser.add_argument(old, action=_DeprecatedStore, new_name=new, **kw)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="plant-emulator",
        description=DESCRIPTION,
        epilog="Run 'plant-emulator run --help' for the options. "
        "Times are in seconds (options ending in -s).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", title="commands")
    what = "play the robot's 28 actuator nodes and the SPAN INS on the bus"
    run = sub.add_parser("run", help=what, description=what)
    run.add_argument("--config", type=Path, default=None, help="gateway.toml ([can], optional [emulator])")
    run.add_argument("--scenario", default="test4", help="scenario name (test1..test4) or TOML path")
    run.add_argument("--robot", type=Path, default=None, help="robot parameter file (default: shipped)")
    run.add_argument(
        "--bus",
        default=None,
        metavar="IFACE",
        help="python-can interface for every bus (socketcan, virtual, ...)",
    )
    run.add_argument("--channel", default=None, help="channel of the drive bus (and the leg bus if alone)")
    run.add_argument("--leg-channel", default=None, help="channel of the cylinder (leg) bus")
    run.add_argument("--clock", choices=CLOCK_MODES, default=None, help="realtime (default) or lockstep")
    run.add_argument(
        "--start",
        choices=("scenario", "rest"),
        default=None,
        help="initial state: the scenario's start (default) or at rest",
    )
    _renamed(
        run, "--duration-s", "--duration", help="stop after this much plant time, s (default: at SIGTERM)"
    )
    _renamed(run, "--rpdo-timeout-s", "--rpdo-timeout", help="drive and cylinder RPDO timeout, s")
    run.add_argument("--auto-start", action="store_true", help="nodes start NMT operational")
    run.add_argument(
        "--plant",
        default=DEFAULT_PLANT_PROFILE,
        help=f"plant profile: ideal, bitnaza or a .toml file (default {DEFAULT_PLANT_PROFILE})",
    )
    run.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of the plant's random models (default: [emulator] ins_seed, 0)",
    )
    run.add_argument("--summary", type=Path, default=None, help="write a JSON summary here at exit")
    run.add_argument("-v", "--verbose", action="store_true", help="log every status line and warning")
    return parser


def run(args: argparse.Namespace) -> int:
    """The ``run`` command: returns the process exit code."""
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    try:
        can_cfg = with_interface(
            load_can_config(args.config), args.bus, args.channel, leg_channel=args.leg_channel, prefix=None
        )
        emu_cfg = load_emulator_config(args.config)
        changes = {}
        if args.clock is not None:
            changes["clock"] = args.clock
        if args.start is not None:
            changes["start"] = args.start
        if args.rpdo_timeout_s is not None:
            changes["drive_rpdo_timeout_s"] = args.rpdo_timeout_s
            changes["cylinder_rpdo_timeout_s"] = args.rpdo_timeout_s
        if args.auto_start:
            changes["auto_start"] = True
        emu_cfg = dataclasses.replace(emu_cfg, **changes)
        params = load_robot_params(args.robot)
        scenario = load_scenario(args.scenario, wheel_radius_m=params.wheel_radius_m)
        check_consistency(can_cfg, params)
        plant = load_plant_profile(args.plant)
        if args.seed is not None and args.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {args.seed}")
    except (
        ConfigError,
        EmulatorConfigError,
        PlantProfileError,
        RobotParamsError,
        ScenarioError,
        ValueError,
        OSError,
    ) as exc:
        print(f"plant-emulator: {exc}", file=sys.stderr)
        return 2

    stop = {"flag": False}

    def _stop(signum: int, frame: object) -> None:
        stop["flag"] = True

    previous = {s: signal.signal(s, _stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        return _serve(args, can_cfg, emu_cfg, params, scenario, lambda: stop["flag"], plant)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _serve(
    args: argparse.Namespace,
    can_cfg: CanConfig,
    emu_cfg: EmulatorConfig,
    params: RobotParams,
    scenario: Scenario,
    should_stop: Callable[[], bool],
    plant: PlantProfile | None = None,
) -> int:
    """Open the buses and run the emulator until ``should_stop()`` or ``--duration-s``."""
    try:
        buses = CanBuses(can_cfg)
    except Exception as exc:  # noqa: BLE001 - python-can raises many kinds; report and exit
        print(f"plant-emulator: cannot open the CAN buses: {exc}", file=sys.stderr)
        return 3
    with buses:
        emu = Emulator(can_cfg, params, scenario, buses, emu_cfg, plant=plant, seed=args.seed)
        print(
            f"plant-emulator: scenario {scenario.name}, plant {emu.plant.name} (seed {emu.models.seed}), "
            f"clock {emu_cfg.clock}, "
            + ", ".join(f"{n}={b.interface}:{b.channel}" for n, b in can_cfg.buses.items()),
            file=sys.stderr,
            flush=True,
        )
        wall0, cpu0 = time.monotonic(), time.process_time()
        emu.run(duration_s=args.duration_s, should_stop=should_stop)
        wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
        print(f"plant-emulator: stopped: {emu.status_line()}", file=sys.stderr, flush=True)
        if args.summary is not None:
            x = emu.physics.state
            args.summary.write_text(
                json.dumps(
                    {
                        "t_s": emu.t_s,
                        "state": [float(v) for v in x],
                        "collisions": emu.physics.collisions,
                        "max_abs_slip": emu.physics.max_abs_slip,
                        "leg_binds": emu.physics.leg_binds,
                        "max_lag_s": emu.max_lag_s,
                        "wall_s": wall,
                        "cpu_s": cpu,
                        "codec_errors": dict(emu.codec.errors),
                        "stats": dict(emu.stats),
                        "plant": emu.models.summary(),
                    },
                    indent=2,
                )
            )
    return 0


def main(argv: list[str] | None = None) -> int:
    prepare_process()  # one BLAS thread, a heap that keeps its memory (hil_gateway.rt)
    args = build_parser().parse_args(argv)
    if args.command == "run":
        return run(args)
    return 2  # pragma: no cover - argparse rejects unknown commands


if __name__ == "__main__":
    sys.exit(main())
