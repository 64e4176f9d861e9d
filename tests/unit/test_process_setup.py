"""The set-up of every process (hil_gateway.rt.prepare_process): one BLAS thread, also after numpy is loaded,
and a heap that keeps its memory (no page faults per cycle from fresh large blocks)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = """
import json, numpy
from threadpoolctl import threadpool_info
before = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
from hil_gateway.rt import limit_numeric_threads
report = limit_numeric_threads()
after = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
import os
print(json.dumps({"before": before, "after": after, "env": os.environ["OPENBLAS_NUM_THREADS"],
                  "report": report["threads"]}))
"""


def test_limit_applies_after_numpy_is_imported() -> None:
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    env["OPENBLAS_NUM_THREADS"] = "2"  # as if a user had asked for more: the gateway overrides it
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True)
    got = json.loads(out.stdout)
    assert got["before"] and max(got["before"]) == 2
    assert got["after"] == [1] * len(got["after"])
    assert got["env"] == "1" and got["report"] == 1


def test_every_command_goes_through_the_limit(monkeypatch) -> None:
    from hil_gateway import cli

    calls = []
    monkeypatch.setattr(cli, "prepare_process", lambda: calls.append(1))
    assert cli.main(["busload"]) in (0, 1)
    assert calls == [1]


HEAP_PROBE = """
import json, os, resource, sys
import numpy as np
if sys.argv[1] == "keep":
    from hil_gateway.rt import prepare_process
    heap = prepare_process()["heap"]
else:
    heap = "default"
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
def cycle():  # what a control cycle does to the heap: eight 1 MiB arrays alive at once, then freed
    arrays = [np.ones(131_072) for _ in range(8)]
    del arrays
cycle()
f0 = faults()
for _ in range(50):
    cycle()
print(json.dumps({"faults": faults() - f0, "heap": heap, "tunables": os.environ.get("GLIBC_TUNABLES", "")}))
"""


def test_the_heap_keeps_its_memory_so_a_cycle_s_fresh_arrays_cost_no_page_faults() -> None:
    """By default glibc gives every large block a fresh mmap: each cycle's arrays page-fault again (0.23 ms
    each in User-Mode Linux, measured; 2.0 us on the host); after prepare_process they are served from a
    heap that stays."""
    env = {k: v for k, v in os.environ.items() if k != "GLIBC_TUNABLES"}
    got = {}
    for mode in ("default", "keep"):
        out = subprocess.run(
            [sys.executable, "-c", HEAP_PROBE, mode], env=env, capture_output=True, text=True, check=True
        )
        got[mode] = json.loads(out.stdout)
    assert got["default"]["faults"] > 50 * 1000  # glibc trims the freed 8 MiB: 2048 fresh pages a cycle
    assert got["keep"]["faults"] < 50, got  # served from the kept heap
    assert got["keep"]["heap"].startswith("rt keep_heap: ok")
    assert "glibc.malloc.trim_threshold" in got["keep"]["tunables"]  # for the processes it starts
