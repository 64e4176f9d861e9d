"""``hil-gateway sim``: closed-loop simulation of a scenario (no CAN); writes metrics.json and PNG plots."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from hil_gateway.commands.common import add_duration_argument, add_plant_arguments
from hil_gateway.control.config import SOLVERS

HELP = "closed-loop simulation of a scenario without CAN (metrics.json + plots)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenario", required=True, help="shipped name (test1..test4, route) or a .toml path"
    )
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--controller", choices=("no1", "no2"), help="override the scenario's controller")
    parser.add_argument("--solver", choices=SOLVERS, default="rti", help="MPC solver (default rti)")
    add_duration_argument(parser, help="simulated time, s (default: the scenario's)")
    parser.add_argument("--robot", type=Path, help="robot parameter file (default: shipped robot.toml)")
    parser.add_argument("--no-horizon-cut", action="store_true", help="disable the eq 13 horizon cut")
    parser.add_argument("--no-plots", action="store_true", help="write metrics.json only")
    parser.add_argument(
        "--plant-surface", help="road surface of the plant (model mismatch; default: scenario's)"
    )
    parser.add_argument("--plant-mass-kg", type=float, help="robot mass of the plant (model mismatch), kg")
    add_plant_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from hil_gateway.control.config import ControllerConfig
    from hil_gateway.hil.report import write_log, write_metrics, write_plots
    from hil_gateway.hil.sim import run_closed_loop
    from hil_gateway.model.params import RobotParamsError, load_robot_params
    from hil_gateway.world.scenario import ScenarioError, load_scenario
    from plant_emulator.profile import PlantProfileError, load_plant_profile

    try:
        params = load_robot_params(args.robot)
        scenario = load_scenario(args.scenario, wheel_radius_m=params.wheel_radius_m)
        plant = load_plant_profile(args.plant)
    except (ScenarioError, RobotParamsError, PlantProfileError) as e:
        print(f"hil-gateway sim: {e}", file=sys.stderr)
        return 2
    if args.seed < 0:
        print("hil-gateway sim: --seed must be >= 0", file=sys.stderr)
        return 2
    if args.duration_s is not None and not args.duration_s > 0:
        print("hil-gateway sim: --duration-s must be > 0", file=sys.stderr)
        return 2
    cfg = ControllerConfig.preset(
        args.controller or scenario.controller, solver=args.solver, horizon_cut=not args.no_horizon_cut
    )
    plant_params = None
    if args.plant_mass_kg is not None:
        if not args.plant_mass_kg > 0:
            print("hil-gateway sim: --plant-mass-kg must be > 0", file=sys.stderr)
            return 2
        plant_params = dataclasses.replace(params, mass_kg=args.plant_mass_kg)
    if args.plant_surface is not None and args.plant_surface not in params.surfaces:
        print(
            f"hil-gateway sim: unknown surface {args.plant_surface!r}; known: {sorted(params.surfaces)}",
            file=sys.stderr,
        )
        return 2
    result = run_closed_loop(
        scenario,
        params,
        cfg,
        duration_s=args.duration_s,
        plant_params=plant_params,
        plant_surface=args.plant_surface,
        plant=plant,
        seed=args.seed,
    )
    out: Path = args.out
    write_metrics(result.metrics, out)
    write_log(result.log, out)
    if not args.no_plots:
        write_plots(result.log, out, scenario=scenario)
    m = result.metrics
    keys = (
        "scenario completed cycles max_abs_error_x_m max_abs_error_y_m max_abs_error_yaw_deg solve_ms_median "
        "solve_ms_p99 fallbacks gamma_active_s collisions max_abs_slip"
    ).split()
    print(json.dumps({k: m[k] for k in keys} | {"plant": f"{plant.name} (seed {args.seed})"}, indent=1))
    print(f"wrote {out / 'metrics.json'}, {out / 'run_log.npz'}" + ("" if args.no_plots else " and plots"))
    return 0 if m["completed"] and not m["diverged"] else 1
