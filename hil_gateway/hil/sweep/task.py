"""The task function of a sweep: one run (closed-loop sim or lockstep demo) -> its record and files.

``run_task`` is what both engines execute (a local worker process or a Ray worker, possibly on another
machine): it writes the run's files into a private temporary folder, reads them back and returns them
with the record, so the caller writes them under ``DIR/runs/<run id>/`` and no shared file system is
needed. It never raises for a failed run: the exception is recorded in the record's ``error``.
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

from hil_gateway.control.config import ControllerConfig
from hil_gateway.hil.demo import DemoOptions, run_demo
from hil_gateway.hil.report import write_log, write_metrics, write_plots
from hil_gateway.hil.sim import run_closed_loop
from hil_gateway.hil.sweep.plant import apply_plant_draws, read_robot_doc
from hil_gateway.hil.sweep.spec import RunTask
from hil_gateway.model.params import robot_params_from_dict
from hil_gateway.rt import prepare_process
from hil_gateway.world.scenario import load_scenario, scenario_from_dict

STATUS_OK = "ok"
STATUS_FAILED = "failed"

TIMING_KEYS = ("wall_s", "cpu_s", "host", "pid", "finished_unix_s")
"""Record keys that depend on where and when a run ran, not on its inputs."""
TIMING_METRICS = (
    "wall_s",
    "solve_ms_median",
    "solve_ms_p99",
    "solve_ms_max",
    "cycle_late_ms",
    "cycle_busy_ms",
)
"""Metrics that are wall-clock measurements (they differ between two runs of the same inputs)."""


def base_record(task: RunTask) -> dict[str, Any]:
    """The part of a run's record that its inputs fix."""
    return {
        "run_id": task.run_id,
        "scenario": task.scenario_label,
        "settings_label": task.settings_label,
        "sample": task.sample,
        "seed": task.seed,
        "inputs": task.inputs(),
    }


def failed_record(task: RunTask, error: str, wall_s: float = 0.0, cpu_s: float = 0.0) -> dict[str, Any]:
    """The record of a run that did not produce metrics."""
    return {
        **base_record(task),
        "status": STATUS_FAILED,
        "metrics": None,
        "error": error,
        "wall_s": wall_s,
        "cpu_s": cpu_s,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "finished_unix_s": time.time(),
    }


def run_task(task: RunTask) -> dict[str, Any]:
    """Run one task; returns ``{"record": {...}, "files": {relative name: bytes}}``.

    The set-up of every command per worker (hil_gateway.rt.prepare_process): one BLAS thread, since the
    MPC's matrices are small and threads of several workers spinning against each other on a shared
    machine only cost time, and a heap that keeps its memory. Called here, so it holds on any engine's
    worker (local pool or Ray).
    """
    prepare_process()
    t0, c0 = time.perf_counter(), time.process_time()
    with tempfile.TemporaryDirectory(prefix="hil-sweep-run-") as tmp:
        out = Path(tmp)
        try:
            metrics = _run(task, out)
        except Exception as e:  # a failed run is a result, never a crash of the sweep
            tb = traceback.format_exc(limit=6).strip().splitlines()[-6:]
            rec = failed_record(
                task, f"{type(e).__name__}: {e}", time.perf_counter() - t0, time.process_time() - c0
            )
            rec["traceback"] = tb
            files = {}
        else:
            rec = {
                **base_record(task),
                "status": STATUS_OK,
                "metrics": metrics,
                "error": None,
                "wall_s": time.perf_counter() - t0,
                "cpu_s": time.process_time() - c0,
                "host": socket.gethostname(),
                "pid": os.getpid(),
                "finished_unix_s": time.time(),
            }
            files = {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    return {"record": rec, "files": files}


def _run(task: RunTask, out: Path) -> dict[str, Any]:
    """The run itself: its files go to ``out``; returns the metrics as written to metrics.json."""
    robot_doc = task.robot_doc if task.robot_doc is not None else read_robot_doc(task.robot)
    params = robot_params_from_dict(robot_doc, src=task.robot or "robot.toml")
    if task.scenario_doc is not None:
        scenario = scenario_from_dict(task.scenario_doc, task.scenario, wheel_radius_m=params.wheel_radius_m)
    else:
        scenario = load_scenario(task.scenario, wheel_radius_m=params.wheel_radius_m)
    cfg = ControllerConfig.preset(
        task.controller or scenario.controller, **{"solver": task.solver, **task.settings}
    )
    setup = apply_plant_draws(task.draws, robot_doc, task.plant_profile)
    if task.mode == "sim":
        res = run_closed_loop(
            scenario,
            params,
            cfg,
            duration_s=task.duration_s,
            plant_params=setup.params,
            plant_surface=setup.surface,
            plant=setup.profile,
            seed=task.seed,
        )
        write_metrics(res.metrics, out)
        write_log(res.log, out)
        if task.plots:
            write_plots(res.log, out, scenario=scenario)
    elif task.mode == "demo":
        if setup.params is not None or setup.surface is not None:
            raise ValueError("the demo's plant cannot take plant draws yet")
        dres = run_demo(
            DemoOptions(
                scenario=task.scenario,
                out=out,
                duration_s=task.duration_s,
                plots=task.plots,
                trace=False,
                telemetry=task.plots,  # MCAP + wide CSV only where the run's pictures are wanted too
                controller=cfg,
            )
        )
        write_log(dres.log, out)
    else:
        raise ValueError(f"unknown mode {task.mode!r}")
    return json.loads((out / "metrics.json").read_text())
