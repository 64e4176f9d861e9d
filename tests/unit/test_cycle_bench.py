"""The gateway cycle benchmark: the gateway alone on a recorded demo trace, every cycle timed."""

from __future__ import annotations

import math

from hil_gateway.hil.cycle_bench import gateway_cycle_benchmark


def test_gateway_cycle_benchmark_times_every_replayed_cycle(tmp_path):
    r = gateway_cycle_benchmark("test1", duration_s=2.0, work_dir=tmp_path)
    assert r["controller"] == "no1" and r["cycles"] >= 80  # 2 s at 20 ms, start-up and 5 cycles left out
    # the drives' TPDOs, the cylinders' status and the INS pieces arrive every cycle
    assert r["feedback_frames_per_cycle"] > 20
    for name in ("cycle", "cycle_cpu", "solve", "other"):
        med, p99, mx = (r[f"{name}_ms_{k}"] for k in ("median", "p99", "max"))
        assert 0.0 < med <= p99 <= mx and math.isfinite(mx)
    # the controller step is part of the cycle
    assert r["cycle_ms_median"] > r["solve_ms_median"]
    # CPU time of a cycle cannot exceed its wall time (single-threaded cycle)
    assert r["cycle_cpu_ms_median"] <= r["cycle_ms_median"] * 1.01 + 0.01
