"""``hil-gateway sweep``: a campaign of closed-loop runs over plant tolerances, seeds and controller settings.

hil-gateway sweep --scenario test1 --samples 8 --out DIR           # local pool, one worker per core
hil-gateway sweep --config SWEEP.toml --set r_u=0.5,2 --out DIR    # a settings grid
hil-gateway sweep --config SWEEP.toml --engine ray --address auto --out DIR
hil-gateway sweep --resume --out DIR                               # finish an interrupted sweep
hil-gateway sweep --rerun DIR SEED                                 # one run again, with its plots
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path

from hil_gateway.commands.common import add_duration_argument
from hil_gateway.control.config import SOLVERS

HELP = "campaign of closed-loop runs (plant draws x seeds x settings grid) on a local pool or Ray"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", help="sweep file (a path, or a shipped name; default: the shipped 'example')"
    )
    parser.add_argument("--out", type=Path, help="output folder (runs.jsonl, summary.json, report/)")
    parser.add_argument(
        "--scenario",
        action="append",
        metavar="NAME|FILE",
        help="scenario to sweep (repeat for several; replaces the sweep file's list)",
    )
    parser.add_argument("--samples", type=int, help="runs per scenario x settings cell")
    parser.add_argument("--seed", type=int, help="sweep seed (each run's seed derives from it)")
    parser.add_argument(
        "--set",
        action="append",
        metavar="KEY=V1,V2,...",
        help="controller-settings grid over a ControllerConfig field (repeat for more keys)",
    )
    parser.add_argument("--mode", choices=("sim", "demo"), help="closed-loop sim or lockstep demo over CAN")
    parser.add_argument("--controller", choices=("no1", "no2"), help="controller preset for every scenario")
    parser.add_argument("--solver", choices=SOLVERS, help="MPC solver")
    add_duration_argument(
        parser, help="simulated time per run, s (default: the sweep file's, else the scenario's)"
    )
    parser.add_argument("--engine", choices=("local", "ray"), default="local", help="where runs execute")
    parser.add_argument(
        "--address", help="ray: cluster address (auto, HOST:PORT, ray://HOST:10001); default: a local Ray"
    )
    parser.add_argument("--workers", type=int, help="local: worker processes (default: one per core)")
    parser.add_argument(
        "--ship-code",
        action="store_true",
        help="ray: send this checkout's code with the job (nodes need only the dependencies)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="complete the sweep in --out, skipping finished runs"
    )
    parser.add_argument("--no-plots", action="store_true", help="summary.json and the tables only")
    parser.add_argument(
        "--rerun",
        nargs=2,
        metavar=("DIR", "SEED"),
        help="rerun the run(s) of seed SEED of the sweep in DIR with plots (narrow with --scenario/--set)",
    )


def _interrupt(signum, frame):  # SIGTERM ends a sweep like Ctrl-C: runs finished so far are kept
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    # one BLAS thread per worker process (set before numpy loads; the workers inherit it)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if args.engine == "ray":
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        if args.address is None:  # a local Ray binds to loopback only
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    from hil_gateway.hil.sweep.campaign import SweepError, load_saved_spec, run_sweep
    from hil_gateway.hil.sweep.engines import EngineError, make_engine
    from hil_gateway.hil.sweep.spec import DEFAULT_SWEEP, SweepSpecError, load_sweep_file, override_spec
    from hil_gateway.hil.sweep.summary import cells_table_text, settings_table_markdown

    prog = "hil-gateway sweep"
    if args.rerun is not None:
        return _rerun(args, prog)
    if args.out is None:
        print(f"{prog}: --out is required", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"{prog}: --workers must be >= 1", file=sys.stderr)
        return 2
    try:
        if args.resume and args.config is None and (args.out / "sweep.json").exists():
            base = load_saved_spec(args.out)
        else:
            base = load_sweep_file(args.config or DEFAULT_SWEEP)
        spec = override_spec(
            base,
            scenarios=args.scenario,
            samples=args.samples,
            seed=args.seed,
            sets=args.set,
            mode=args.mode,
            controller=args.controller,
            solver=args.solver,
            duration_s=args.duration_s,
        )
        engine = make_engine(
            args.engine, workers=args.workers, address=args.address, ship_code=args.ship_code
        )
    except (SweepSpecError, SweepError, EngineError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    old = signal.signal(signal.SIGTERM, _interrupt)
    try:
        res = run_sweep(spec, args.out, engine, resume=args.resume, plots=not args.no_plots)
    except (SweepError, EngineError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a second Ctrl-C while the report of an interrupted sweep was written
        print(
            f"{prog}: interrupted; finish with: hil-gateway sweep --resume --out {args.out}", file=sys.stderr
        )
        return 130
    finally:
        signal.signal(signal.SIGTERM, old)
    s = res.summary or {}
    print(cells_table_text(s))
    table = settings_table_markdown(s)
    if table:
        print()
        print(table)
    print(
        f"{res.ran} runs now, {res.skipped} already done, {s.get('runs_failed', 0)} failed of "
        f"{s.get('runs_recorded', 0)}/{len(res.tasks)} recorded; wall {res.wall_s:.1f} s -> "
        f"{args.out / 'summary.json'}"
    )
    if res.interrupted:
        print(
            f"{prog}: interrupted; finish with: hil-gateway sweep --resume --out {args.out}", file=sys.stderr
        )
        return 130
    return 0 if s.get("runs_failed", 0) == 0 else 1


def _rerun(args: argparse.Namespace, prog: str) -> int:
    from hil_gateway.hil.sweep.campaign import SweepError, rerun
    from hil_gateway.hil.sweep.spec import SweepSpecError, parse_set_arg, settings_label

    out, seed_txt = args.rerun
    try:
        seed = int(seed_txt)
    except ValueError:
        print(f"{prog}: --rerun SEED must be an integer, got {seed_txt!r}", file=sys.stderr)
        return 2
    if args.scenario is not None and len(args.scenario) > 1:
        print(f"{prog}: --rerun takes at most one --scenario", file=sys.stderr)
        return 2
    label = None
    if args.set:
        try:
            pairs = [parse_set_arg(a) for a in args.set]
        except SweepSpecError as e:
            print(f"{prog}: {e}", file=sys.stderr)
            return 2
        if any(len(v) != 1 for _, v in pairs):
            print(f"{prog}: with --rerun, --set takes one value per key (it picks a cell)", file=sys.stderr)
            return 2
        label = settings_label({k: v[0] for k, v in pairs})
    try:
        results = rerun(
            Path(out), seed, scenario=args.scenario[0] if args.scenario else None, settings_label=label
        )
    except (SweepError, SweepSpecError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    worst = 0
    for r in results:
        m = r.record.get("metrics") or {}
        keys = ("completed", "collisions", "max_abs_error_x_m", "max_abs_error_y_m", "max_abs_error_yaw_deg")
        print(f"{r.task.run_id} (seed {r.task.seed}) -> {r.folder}")
        if r.record.get("error"):
            print(f"  failed: {r.record['error']}")
            worst = 1
        else:
            print("  " + json.dumps({k: m.get(k) for k in keys}))
        if r.recorded is None:
            print("  (the sweep had not recorded this run)")
        elif r.differences:
            print("  differs from the recorded run: " + "; ".join(r.differences[:8]))
        else:
            print("  same metrics as the recorded run (wall-clock figures aside)")
    return worst
