"""The gateway's own cycle, without the emulator in the process (issue 10, item 4).

A lockstep embedded demo records a CAN trace; the gateway is then rebuilt as the service builds it
(``traces.replay_check.build_gateway``: same codec, estimator, CiA 402 master, supervisor, controller) on a
replay bus and fed the trace period by period. Each ``Gateway.cycle`` call is timed as a whole: decode of
every feedback frame, estimator, trigger, MPC, encode, status. The controller's own solve time comes from the
cycle records, so the rest of the cycle (the gateway's frame and bookkeeping work) is the difference.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from hil_gateway.can.codec import Codec
from hil_gateway.can.config import load_can_config
from hil_gateway.hil.demo import TRACE_NAME, DemoOptions, run_demo
from hil_gateway.service.config import load_service_config
from hil_gateway.service.record import CycleRecord
from hil_gateway.traces.decode import trace_buses
from hil_gateway.traces.obstacle_log import EVENTS_NAME, ReplayPerception, read_obstacle_events
from hil_gateway.traces.replay_check import (
    ReplayBuses,
    build_gateway,
    last_running_cycle,
    replay,
    split_cycles,
)
from hil_gateway.traces.tracefile import read_trace
from hil_gateway.world.scenario import load_scenario


def _stats(name: str, values_s: list[float]) -> dict[str, float]:
    ms = 1e3 * np.asarray(values_s, dtype=float)
    return {
        f"{name}_ms_median": float(np.median(ms)),
        f"{name}_ms_p99": float(np.percentile(ms, 99)),
        f"{name}_ms_max": float(np.max(ms)),
        f"{name}_ms_mean": float(np.mean(ms)),
    }


def gateway_cycle_benchmark(
    scenario: str = "test1", duration_s: float = 12.0, skip_cycles: int = 5, work_dir: Path | None = None
) -> dict:
    """Time ``Gateway.cycle`` over a recorded lockstep demo of ``scenario`` (``duration_s`` of mission time).

    Returns ``cycle_ms_*`` (median, p99, max, mean of the whole cycle, wall time), ``cycle_cpu_ms_*``
    (the same cycles' thread CPU time: on a shared machine the wall time's tail holds the moments other
    processes took the CPU, which a core of its own on the robot PC does not see), ``solve_ms_*`` (the
    controller's step inside it), ``other_ms_*`` (the cycle without the controller step: frames,
    estimator, CiA 402, supervisor, status), the cycle count and the feedback frames per cycle. The first
    ``skip_cycles`` running cycles (start-up, cold start) are left out.
    """
    with tempfile.TemporaryDirectory(prefix="cycle-bench-") as tmp:
        out = Path(work_dir or tmp)
        run_demo(DemoOptions(scenario=scenario, out=out, duration_s=duration_s, plots=False))
        trace = out / TRACE_NAME
        tb = trace_buses(trace, load_can_config())
        can_cfg = tb.can_cfg
        cycles = split_cycles(read_trace(trace), Codec(can_cfg), tb.channel_map, can_cfg.sync_buses()[0])
        events = out / EVENTS_NAME
        perception = ReplayPerception(read_obstacle_events(events)) if events.is_file() else None
        sc = load_scenario(scenario)
        buses = ReplayBuses()
        gw, codec, _ = build_gateway(load_service_config(), can_cfg, sc, {}, buses, "lockstep", perception)
    last = last_running_cycle(cycles)
    cycles = cycles[: (last or 0) + 1]
    records: list[CycleRecord] = []
    gw.add_hook(records.append)
    cycle_s: list[float] = []
    cpu_s: list[float] = []
    replay(cycles, gw, buses, codec, True, can_cfg.control_period_s, None, perception, cycle_s, cpu_s)
    stepped = [k for k, r in enumerate(records) if r.command is not None and np.isfinite(r.solve_s)][
        skip_cycles:
    ]
    if not stepped:
        raise RuntimeError(f"the replayed gateway never stepped its controller ({len(records)} cycles)")
    total = [cycle_s[k] for k in stepped]
    solve = [records[k].solve_s for k in stepped]
    return {
        "scenario": sc.name,
        "controller": sc.controller,
        "cycles": len(stepped),
        "feedback_frames_per_cycle": float(np.mean([len(cycles[k].feedback) for k in stepped])),
        **_stats("cycle", total),
        **_stats("cycle_cpu", [cpu_s[k] for k in stepped]),
        **_stats("solve", solve),
        **_stats("other", [a - b for a, b in zip(total, solve, strict=True)]),
    }
