"""Solve-time benchmark: controllers No.1/No.2 x solvers (RTI; IPOPT and FATROP to convergence) on the
same closed-loop trajectory.

1. A reference closed-loop run (Test 1, No.1, RTI) records the plant state of every cycle.
2. Each (controller, solver) entry gets a fresh controller and steps through the same recorded states in
   a window of cycles (warm-starting from its own previous solution, as in closed loop); the first
   cycle (cold start) is left out of the statistics. ``hil-gateway bench`` steps the converged baselines
   (IPOPT, its L-BFGS variant, FATROP) of a controller alternately cycle by cycle (``replay_interleaved``)
   so that they see the same machine load; the speed-up is against the fastest of them
   (``add_speedups``).
3. The process is pinned to one CPU core (``os.sched_setaffinity``) and the BLAS to one thread.

Also measures the event-triggering figure on Test 4: controller time per cycle with the event-based
scheme (horizon cut at the switch times, eq 13) against the time-varying problem over the full horizon
every cycle (no cut), on the same recorded states.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.controller import EventMpcController
from hil_gateway.hil.sim import run_closed_loop
from hil_gateway.model.params import RobotParams
from hil_gateway.world.scenario import Scenario


@dataclass
class Trajectory:
    """Recorded closed-loop states: t (n,), x (n, 10) and the obstacles seen at each cycle."""

    t: np.ndarray
    x: np.ndarray
    obstacles: list


def pin_to_one_core() -> int | None:
    """Pin this process to one CPU (the last one it may use); returns it (None if not supported)."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
        return cpus[-1]
    except (AttributeError, OSError):
        return None


def record_trajectory(scenario: Scenario, params: RobotParams, cfg: ControllerConfig) -> Trajectory:
    """Closed-loop run; the states and perceived obstacles of every cycle."""
    res = run_closed_loop(scenario, params, cfg)
    a = res.log.arrays()
    obstacles = [scenario.visible_obstacles(x[0], x[1], x[2], t) for t, x in zip(a["t"], a["x"], strict=True)]
    return Trajectory(t=a["t"], x=a["x"], obstacles=obstacles)


def replay(
    traj: Trajectory, scenario: Scenario, params: RobotParams, cfg: ControllerConfig, start: int, cycles: int
) -> dict:
    """Step a fresh controller through traj[start : start + cycles]; solve-time statistics in ms."""
    return replay_interleaved(traj, scenario, params, [cfg], start, cycles)[0]


def replay_interleaved(
    traj: Trajectory,
    scenario: Scenario,
    params: RobotParams,
    cfgs: list[ControllerConfig],
    start: int,
    cycles: int,
) -> list[dict]:
    """Like ``replay`` for several configurations stepped alternately cycle by cycle, so that all of them
    see the same machine load (for comparisons on a shared machine)."""
    ctls = [EventMpcController(cfg, params, scenario) for cfg in cfgs]
    end = min(len(traj.t), start + cycles)
    rec = [{"solve": [], "cpu": [], "gamma": [], "ok": [], "n_eff": [], "iterations": []} for _ in cfgs]
    for k in range(start, end):
        for ctl, r in zip(ctls, rec, strict=True):
            c0 = time.process_time()
            cmd = ctl.step(float(traj.t[k]), traj.x[k], traj.obstacles[k])
            r["cpu"].append(time.process_time() - c0)
            r["solve"].append(cmd.solve_s)
            r["gamma"].append(cmd.gamma)
            r["ok"].append(cmd.solver_ok)
            r["n_eff"].append(cmd.info["n_eff"])
            r["iterations"].append(cmd.info["iterations"])
    return [_stats(cfg, ctl, r) for cfg, ctl, r in zip(cfgs, ctls, rec, strict=True)]


def _stats(cfg: ControllerConfig, ctl: EventMpcController, r: dict) -> dict:
    s = np.array(r["solve"][1:]) * 1e3
    c = np.array(r["cpu"][1:]) * 1e3
    g = np.array(r["gamma"][1:], bool)
    ok = r["ok"]
    return {
        "controller": cfg.name,
        "solver": cfg.solver,
        "np_steps": cfg.np_steps,
        "nc_steps": cfg.nc_steps,
        "horizon_cut": cfg.horizon_cut,
        "cycles": int(len(s)),
        "solve_ms_median": float(np.median(s)),
        "solve_ms_p99": float(np.percentile(s, 99)),
        "solve_ms_max": float(np.max(s)),
        "solve_ms_mean": float(np.mean(s)),
        "cpu_ms_median": float(np.median(c)),
        "cpu_ms_p99": float(np.percentile(c, 99)),
        "cpu_ms_max": float(np.max(c)),
        "cpu_ms_mean": float(np.mean(c)),
        "cpu_ms_mean_gamma1": float(np.mean(c[g])) if np.any(g) else None,
        "cpu_ms_mean_gamma0": float(np.mean(c[~g])) if np.any(~g) else None,
        "n_eff_mean": float(np.mean(r["n_eff"][1:])),
        "iterations_mean": float(np.mean(r["iterations"][1:])),
        "fallbacks": int(np.sum(~np.array(ok[1:], bool))),
        "build": getattr(ctl.solver, "build", getattr(ctl.model, "build", "")),
    }


CONVERGED_SOLVERS = ("ipopt", "ipopt-lbfgs", "fatrop")
"""Bench entries (solver labels) whose solver runs to convergence: the baselines of the speed-up."""


def add_speedups(entries: list[dict]) -> None:
    """Per controller: ``fastest_converged_solver`` (lowest median among the converged baselines of the
    same run), ``speedup_vs_fastest_converged`` and ``speedup_vs_ipopt`` (exact-Hessian IPOPT) of each
    entry, as ratios of the median solve times (None without such a baseline)."""
    for e in entries:
        same = [b for b in entries if b["controller"] == e["controller"]]
        conv = [b for b in same if b["solver"] in CONVERGED_SOLVERS and b["fallbacks"] == 0]
        best = min(conv, key=lambda b: b["solve_ms_median"], default=None)
        ipopt = next((b for b in same if b["solver"] == "ipopt"), None)
        e["fastest_converged_solver"] = None if best is None else best["solver"]
        e["speedup_vs_fastest_converged"] = (
            None if best is None else best["solve_ms_median"] / e["solve_ms_median"]
        )
        e["speedup_vs_ipopt"] = None if ipopt is None else ipopt["solve_ms_median"] / e["solve_ms_median"]
