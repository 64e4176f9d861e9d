"""``python -m hil_gateway.commands.plant_side``: the demo's plant side as a separate process.

Started by ``hil-gateway demo --bus socketcan`` (``hil_gateway.hil.demo``): the plant emulator, the perception
stand-in (zenoh, connecting to the gateway's peer) and the scripted faults (``hil_gateway.hil.plant_side``)
on the given channel, until SIGTERM/SIGINT; then the plant's report is written as JSON. Not a registered
``hil-gateway`` sub-command.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import zenoh

from hil_gateway.can.buses import with_interface
from hil_gateway.can.config import load_can_config
from hil_gateway.hil.perception_standin import (
    PerceptionStandIn,
    PerceptionStandInConfig,
    ZenohPerceptionStandIn,
)
from hil_gateway.hil.plant_side import DirectBuses, PlantSide, parse_faults
from hil_gateway.perception.zenoh_link import load_config
from hil_gateway.world.scenario import load_scenario
from plant_emulator.config import EmulatorConfig
from plant_emulator.profile import load_plant_profile

PROG = "python -m hil_gateway.commands.plant_side"
HELP = "the demo's plant side (emulator, perception stand-in, scripted faults) as a separate process"


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--scenario", required=True, help="scenario name or file (the gateway's)")
    ap.add_argument(
        "--bus", default="socketcan", metavar="IFACE", help="python-can interface (default socketcan)"
    )
    ap.add_argument("--channel", default="vcan0", help="the channel of both device groups (default vcan0)")
    ap.add_argument("--clock", default="lockstep", help="lockstep (default) or realtime")
    ap.add_argument(
        "--zenoh-connect", default=None, help="tcp/127.0.0.1:PORT of the gateway (no zenoh if absent)"
    )
    ap.add_argument(
        "--perception-latency-s", type=float, default=0.1, help="delay of the obstacle events, s (0.1)"
    )
    ap.add_argument("--perception-range-m", type=float, default=None, help="report range of the stand-in, m")
    ap.add_argument("--faults", default=None, help="JSON list of faults")
    ap.add_argument(
        "--report", type=Path, required=True, help="JSON report of the plant side, written at exit"
    )
    ap.add_argument("--ready-file", type=Path, default=None, help="touched once the plant listens")
    ap.add_argument(
        "--plant", default=None, help="plant profile name or file (default: DEFAULT_PLANT_PROFILE)"
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the plant's random models")


def main(argv: list[str] | None = None) -> int:
    """Parse the command line and run."""
    ap = argparse.ArgumentParser(prog=PROG, description=HELP)
    add_arguments(ap)
    return run(ap.parse_args(argv))


def run(a: argparse.Namespace) -> int:
    """Run the plant side until SIGTERM/SIGINT, then write the report; returns the exit code."""
    can_cfg = with_interface(load_can_config(), a.bus, a.channel)
    scenario = load_scenario(a.scenario)
    buses = DirectBuses(can_cfg)
    session = None
    perception = None
    if a.zenoh_connect:
        session = zenoh.open(load_config(listen=[], connect=[a.zenoh_connect]))
        cfg = PerceptionStandInConfig(
            latency_s=a.perception_latency_s, detection_range_m=a.perception_range_m
        )
        # realtime stamps: the plant side sets the offset every period (PlantSide._on_period)
        perception = ZenohPerceptionStandIn(session, lambda pub: PerceptionStandIn(scenario, cfg, pub))
    side = PlantSide(
        can_cfg,
        scenario,
        buses,
        EmulatorConfig(clock=a.clock),
        perception,
        parse_faults(a.faults),
        plant=load_plant_profile(a.plant),
        seed=a.seed,
    )
    stop = {"flag": False}

    def on_signal(signum: int, frame: Any) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    side.emulator.start()
    if a.ready_file:
        a.ready_file.write_text("ready\n")
    cpu0 = time.process_time()
    try:
        side.emulator.run(should_stop=lambda: stop["flag"])
    finally:
        rep = side.finish()
        rep.cpu_s = time.process_time() - cpu0
        a.report.write_text(json.dumps(asdict(rep)))
        if perception is not None:
            perception.close()
        if session is not None:
            session.close()
        buses.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
