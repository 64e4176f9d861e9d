"""``hil-gateway bench``: MPC solve-time benchmark (No.1/No.2 x rti/ipopt/fatrop) and the event-triggering
figure."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "benchmark the MPC solvers on one closed-loop trajectory (bench.json)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output folder (bench.json)")
    parser.add_argument("--scenario", default="test1", help="scenario of the recorded trajectory (test1)")
    parser.add_argument("--start", type=int, default=150, help="first cycle of the window (150 = 3 s)")
    parser.add_argument("--cycles", type=int, default=300, help="cycles in the window for RTI (300)")
    parser.add_argument(
        "--ipopt-cycles", type=int, default=100, help="cycles in the window for IPOPT and FATROP (100)"
    )
    parser.add_argument("--no-lbfgs", action="store_true", help="skip the IPOPT limited-memory variant")
    parser.add_argument("--no-fatrop", action="store_true", help="skip the FATROP baseline")
    parser.add_argument(
        "--event-figure-only", action="store_true", help="only the Test 4 event-trigger figure"
    )
    parser.add_argument("--no-event-figure", action="store_true", help="skip the Test 4 event-trigger figure")
    parser.add_argument(
        "--no-cycle", action="store_true", help="skip the gateway cycle benchmark (a recorded demo replayed)"
    )
    parser.add_argument(
        "--cycle-mission-s", type=float, default=12.0, help="mission time of the demo recorded for it, s (12)"
    )


def run(args: argparse.Namespace) -> int:
    from hil_gateway.control.config import ControllerConfig
    from hil_gateway.hil.bench import (
        add_speedups,
        pin_to_one_core,
        record_trajectory,
        replay_interleaved,
    )
    from hil_gateway.model.params import load_robot_params
    from hil_gateway.world.scenario import load_scenario

    cpu = pin_to_one_core()
    params = load_robot_params()
    scenario = load_scenario(args.scenario, wheel_radius_m=params.wheel_radius_m)
    print(f"pinned to CPU {cpu}; recording the closed-loop trajectory of {scenario.name} (No.1, RTI) ...")
    traj = (
        record_trajectory(scenario, params, ControllerConfig.preset("no1"))
        if not args.event_figure_only
        else None
    )
    variants = (
        ("rti", {"solver": "rti"}, args.cycles),
        ("ipopt", {"solver": "ipopt"}, args.ipopt_cycles),
        ("ipopt-lbfgs", {"solver": "ipopt", "ipopt_hessian": "limited-memory"}, args.ipopt_cycles),
        ("fatrop", {"solver": "fatrop"}, args.ipopt_cycles),
    )
    variants = tuple(
        v
        for v in variants
        if not ((v[0] == "ipopt-lbfgs" and args.no_lbfgs) or (v[0] == "fatrop" and args.no_fatrop))
    )
    entries = []
    for name in ("no1", "no2") if traj is not None else ():
        # the RTI alone; the converged baselines stepped alternately cycle by cycle (same machine load)
        for group in ([v for v in variants if v[0] == "rti"], [v for v in variants if v[0] != "rti"]):
            if not group:
                continue
            cycles = group[0][2]
            labels = ", ".join(v[0] for v in group)
            print(f"  {name} {labels}: {cycles} cycles from cycle {args.start} ...", flush=True)
            cfgs = [ControllerConfig.preset(name, **v[1]) for v in group]
            for (label, _, _), entry in zip(
                group, replay_interleaved(traj, scenario, params, cfgs, args.start, cycles), strict=True
            ):
                entry["solver"] = label
                entries.append(entry)
    add_speedups(entries)  # against the fastest converged solver of the same run (and IPOPT)
    out = {"scenario": scenario.name, "cpu": cpu, "window_start_cycle": args.start, "entries": entries}

    def ratio(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}x"

    print()
    head = (
        "controller",
        "solver",
        "cycles",
        "fails",
        "iter",
        "median ms",
        "p99 ms",
        "max ms",
        "vs fastest",
        "vs ipopt",
    )
    print("{:>10} {:>11} {:>6} {:>5} {:>6} {:>10} {:>8} {:>8} {:>10} {:>9}".format(*head))
    for e in entries:
        print(
            f"{e['controller']:>10} {e['solver']:>11} {e['cycles']:>6} {e['fallbacks']:>5} "
            f"{e['iterations_mean']:>6.2f} "
            f"{e['solve_ms_median']:>10.3f} {e['solve_ms_p99']:>8.3f} {e['solve_ms_max']:>8.3f} "
            f"{ratio(e['speedup_vs_fastest_converged']):>10} {ratio(e['speedup_vs_ipopt']):>9}"
        )
    for name in dict.fromkeys(e["controller"] for e in entries):
        best = next(e["fastest_converged_solver"] for e in entries if e["controller"] == name)
        print(f"{name}: fastest converged solver (no failed cycle): {best}")

    if not args.no_event_figure:
        sc4 = load_scenario("test4", wheel_radius_m=params.wheel_radius_m)
        print(f"\nevent-trigger figure: recording {sc4.name} (No.1, RTI) ...", flush=True)
        traj4 = record_trajectory(sc4, params, ControllerConfig.preset("no1"))
        n = len(traj4.t)
        event, full = replay_interleaved(
            traj4,
            sc4,
            params,
            [ControllerConfig.preset("no1"), ControllerConfig.preset("no1", horizon_cut=False)],
            0,
            n,
        )
        out["event_trigger_test4"] = {
            "event_based": event,
            "time_varying_every_cycle": full,
            "cpu_saving_percent": 100.0 * (1.0 - event["cpu_ms_mean"] / full["cpu_ms_mean"]),
            "condensed_stages_saving_percent": 100.0 * (1.0 - event["n_eff_mean"] / full["n_eff_mean"]),
        }
        print(
            f"Test 4 CPU per cycle: event-based {event['cpu_ms_mean']:.3f} ms, time-varying full horizon "
            f"{full['cpu_ms_mean']:.3f} ms, saving {out['event_trigger_test4']['cpu_saving_percent']:.1f} %"
        )

    if not args.no_cycle and not args.event_figure_only:
        from hil_gateway.hil.cycle_bench import gateway_cycle_benchmark

        print(f"\ngateway cycle: a {args.cycle_mission_s:g} s lockstep demo of {scenario.name} replayed ...")
        cyc = gateway_cycle_benchmark(scenario.name, args.cycle_mission_s)
        out["cycle"] = cyc
        print(
            f"gateway cycle ({cyc['controller']}, {cyc['cycles']} cycles, "
            f"{cyc['feedback_frames_per_cycle']:.0f} feedback frames each): "
            f"median {cyc['cycle_ms_median']:.2f} ms, p99 {cyc['cycle_ms_p99']:.2f} ms, "
            f"max {cyc['cycle_ms_max']:.2f} ms (thread CPU: median {cyc['cycle_cpu_ms_median']:.2f}, p99 "
            f"{cyc['cycle_cpu_ms_p99']:.2f} ms); controller step median {cyc['solve_ms_median']:.2f} ms, "
            f"the rest median {cyc['other_ms_median']:.2f} ms"
        )

    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out / 'bench.json'}")
    return 0
