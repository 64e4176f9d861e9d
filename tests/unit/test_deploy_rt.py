"""Real-time knobs (hil_gateway/rt.py): config validation, and each knob's report matches what the kernel did.

Each knob runs in a child process so the test process keeps its normal scheduling and memory.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hil_gateway.rt import RtConfig, rt_config_from_dict

ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import gc, json, os, sys
sys.path.insert(0, sys.argv[1])
from hil_gateway.rt import RtConfig, RtError, apply_rt
cfg = RtConfig(**json.loads(sys.argv[2]))
out = {}
try:
    report = apply_rt(cfg, include_gc=True)
    out["results"] = [[r.name, r.requested, r.ok, r.detail] for r in report.results]
except RtError as exc:
    out["error"] = str(exc)
out["policy_fifo"] = os.sched_getscheduler(0) == os.SCHED_FIFO
out["priority"] = os.sched_getparam(0).sched_priority
out["affinity"] = sorted(os.sched_getaffinity(0))
out["frozen"] = gc.get_freeze_count()
with open("/proc/self/status") as f:
    out["vmlck_kb"] = int(next(l for l in f if l.startswith("VmLck:")).split()[1])
print(json.dumps(out))
"""


def _run_child(cfg: dict, prefix: list[str] | None = None) -> dict:
    cmd = [*(prefix or []), sys.executable, "-c", CHILD, str(ROOT), json.dumps(cfg)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_config_parsing_and_clear_errors():
    cfg = rt_config_from_dict(
        {"sched_fifo_priority": 80, "cpu_affinity": [2, 3], "lock_memory": True, "freeze_gc": True}
    )
    assert cfg == RtConfig(80, (2, 3), True, True, False)
    assert rt_config_from_dict(None) == RtConfig()
    for raw, words in [
        ({"sched_fifo_priority": 0}, "1..99"),
        ({"sched_fifo_priority": 100}, "1..99"),
        ({"sched_fifo_priority": "80"}, "1..99"),
        ({"cpu_affinity": []}, "non-empty list"),
        ({"cpu_affinity": [-1]}, "CPU numbers"),
        ({"lock_memory": "yes"}, "true or false"),
        ({"priority": 3}, "priority: unknown key"),
    ]:
        with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
            rt_config_from_dict(raw)


def test_every_knob_reports_what_the_kernel_actually_did():
    cpu = min(os.sched_getaffinity(0))
    out = _run_child(
        {"sched_fifo_priority": 10, "cpu_affinity": [cpu], "lock_memory": True, "freeze_gc": True}
    )
    results = {name: (requested, ok, detail) for name, requested, ok, detail in out["results"]}
    assert results["cpu_affinity"][1] and out["affinity"] == [cpu]
    # FIFO and mlockall depend on privileges: whatever happened, the report must say it truthfully
    assert results["sched_fifo"][1] == out["policy_fifo"]
    if out["policy_fifo"]:
        assert out["priority"] == 10
    assert results["lock_memory"][1] == (out["vmlck_kb"] > 0)
    assert results["freeze_gc"][1] and out["frozen"] > 0


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="setpriv (util-linux) not installed")
def test_without_privileges_failures_are_reported_not_fatal_unless_required():
    # drop CAP_SYS_NICE and CAP_IPC_LOCK from the bounding set: an unprivileged service without
    # LimitRTPRIO/LimitMEMLOCK (RLIMIT_RTPRIO is 0 by default)
    prefix = ["setpriv", "--bounding-set", "-sys_nice,-ipc_lock", "prlimit", "--rtprio=0", "--memlock=65536"]
    probe = subprocess.run([*prefix, "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot drop capabilities here: {probe.stderr.strip()}")
    out = _run_child({"sched_fifo_priority": 10, "lock_memory": True}, prefix)
    results = {name: (requested, ok, detail) for name, requested, ok, detail in out["results"]}
    assert results["sched_fifo"][:2] == (True, False) and "LimitRTPRIO" in results["sched_fifo"][2]
    assert results["lock_memory"][:2] == (True, False) and "LimitMEMLOCK" in results["lock_memory"][2]
    assert not out["policy_fifo"] and out["vmlck_kb"] == 0
    out = _run_child({"sched_fifo_priority": 10, "required": True}, prefix)
    assert "required real-time settings failed" in out["error"] and "sched_fifo" in out["error"]


def test_the_harness_priority_is_undone_and_the_cpu_clock_step_is_measured():
    """set_fifo_priority then set_normal_policy leaves the thread at SCHED_OTHER (the demo does this after a
    realtime run, so a test process is not left at SCHED_FIFO); cpu_clock_step_s sees the clock move."""
    script = (
        "import json, os, sys; sys.path.insert(0, sys.argv[1]);"
        "from hil_gateway.rt import cpu_clock_step_s, set_fifo_priority, set_normal_policy;"
        "r = set_fifo_priority(10); during = os.sched_getscheduler(0) == os.SCHED_FIFO;"
        "set_normal_policy();"
        "print(json.dumps({'ok': r.ok, 'during': during, 'after': os.sched_getscheduler(0) == os.SCHED_OTHER,"
        "'step': cpu_clock_step_s()}))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script, str(ROOT)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["during"] == out["ok"] and out["after"]
    assert 0.0 < out["step"] < 0.05
