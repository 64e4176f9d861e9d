"""Real-time knobs for the control process: SCHED_FIFO priority, CPU affinity, memory locking, frozen GC.

Each knob is optional (configuration ``[rt]``, see deploy/gateway.toml), reported at start, and a failure is
reported, not fatal, unless ``required = true``. Linux only (other systems report "not supported").

Call :func:`apply_rt` from the control thread *after* the CAN buses and the zenoh session are open:
``sched_setscheduler``/``sched_setaffinity`` with pid 0 act on the calling thread (and threads it creates
later inherit them), so zenoh's and python-can's helper threads started earlier keep the normal policy and
cannot starve the control loop. Call :func:`freeze_gc` once start-up allocation is done (before the first
control cycle): objects alive at that point are moved to a permanent generation the collector never scans,
which shortens the collection pauses during the loop.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from threadpoolctl import threadpool_info, threadpool_limits

from hil_gateway.errors import ConfigError, HilError
from hil_gateway.tomlconf import Table

HARNESS_FIFO_PRIORITY = 50
"""SCHED_FIFO priority the HIL harness gives the gateway's control thread in a realtime run (hil-gateway
demo ``--rt-priority``), below the 80 of deploy/gateway.toml."""
MCL_CURRENT = 1  # <sys/mman.h>
MCL_FUTURE = 2


class RtError(HilError, RuntimeError):
    """A real-time knob marked required could not be applied (the message lists which and why)."""


class RtConfigError(ConfigError):
    """A bad value in the ``[rt]`` table."""


@dataclass(frozen=True)
class RtConfig:
    """Real-time settings (``[rt]`` table).

    Attributes:
        sched_fifo_priority: SCHED_FIFO priority 1..99 for the control thread (None: keep SCHED_OTHER).
        cpu_affinity: CPUs the control thread may run on, e.g. (3,) with ``isolcpus=3`` (None: all).
        lock_memory: mlockall(MCL_CURRENT | MCL_FUTURE): memory never paged out (fresh mappings still fault
            once when made: :func:`keep_heap`, done by every process, keeps the heap from making them).
        freeze_gc: gc.freeze() after start-up.
        required: a knob that fails raises RtError instead of being reported and skipped.
    """

    sched_fifo_priority: int | None = None
    cpu_affinity: tuple[int, ...] | None = None
    lock_memory: bool = False
    freeze_gc: bool = False
    required: bool = False


@dataclass(frozen=True)
class KnobResult:
    """Outcome of one knob: ``name``, whether it was asked for, whether it took effect, and what happened."""

    name: str
    requested: bool
    ok: bool
    detail: str

    def line(self) -> str:
        state = "off" if not self.requested else ("ok" if self.ok else "FAILED")
        return f"rt {self.name}: {state}: {self.detail}"


@dataclass
class RtReport:
    """What :func:`apply_rt` did, one KnobResult per knob."""

    results: list[KnobResult] = field(default_factory=list)

    @property
    def failures(self) -> list[KnobResult]:
        return [r for r in self.results if r.requested and not r.ok]

    def lines(self) -> list[str]:
        return [r.line() for r in self.results]


def rt_config_from_dict(raw: dict[str, Any] | None, file: str | Path | None = None) -> RtConfig:
    """Build and validate RtConfig from the ``[rt]`` table; RtConfigError (a ValueError) names the key."""
    t = Table(raw or {}, "rt", file=file, error=RtConfigError)
    t.check_keys({"sched_fifo_priority", "cpu_affinity", "lock_memory", "freeze_gc", "required"})
    prio = t.get("sched_fifo_priority")
    if prio is False:  # false = absent
        prio = None
    if prio is not None:
        prio = t.check_integer("sched_fifo_priority", prio, ge=1, le=99, note="or absent")
    cpus = t.get("cpu_affinity")
    if cpus is not None:
        if not isinstance(cpus, list) or not cpus or not all(isinstance(c, int) and c >= 0 for c in cpus):
            raise t.fail("cpu_affinity", f"must be a non-empty list of CPU numbers >= 0, got {cpus!r}")
        cpus = tuple(cpus)
    flags = {key: t.flag(key, False) for key in ("lock_memory", "freeze_gc", "required")}
    return RtConfig(sched_fifo_priority=prio, cpu_affinity=cpus, **flags)


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def set_fifo_priority(priority: int) -> KnobResult:
    """SCHED_FIFO at ``priority`` for the calling thread (needs CAP_SYS_NICE or RLIMIT_RTPRIO >= priority)."""
    if not hasattr(os, "sched_setscheduler"):
        return KnobResult("sched_fifo", True, False, "not supported on this system")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        hint = " (grant LimitRTPRIO= in the systemd unit or CAP_SYS_NICE)" if exc.errno == 1 else ""
        return KnobResult("sched_fifo", True, False, f"priority {priority}: {exc.strerror}{hint}")
    got = os.sched_getscheduler(0)
    if got != os.SCHED_FIFO:
        return KnobResult("sched_fifo", True, False, f"asked for SCHED_FIFO, kernel reports policy {got}")
    return KnobResult("sched_fifo", True, True, f"SCHED_FIFO priority {os.sched_getparam(0).sched_priority}")


def set_affinity(cpus: Sequence[int]) -> KnobResult:
    """Pin the calling thread to ``cpus``."""
    if not hasattr(os, "sched_setaffinity"):
        return KnobResult("cpu_affinity", True, False, "not supported on this system")
    try:
        os.sched_setaffinity(0, set(cpus))
    except (OSError, ValueError) as exc:
        return KnobResult("cpu_affinity", True, False, f"CPUs {sorted(cpus)}: {exc}")
    return KnobResult("cpu_affinity", True, True, f"CPUs {sorted(os.sched_getaffinity(0))}")


def set_normal_policy() -> None:
    """Back to SCHED_OTHER for the calling thread (after :func:`set_fifo_priority`, e.g. when a demo run in
    a test process ends); nothing where the system has no scheduling policies."""
    if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def lock_memory() -> KnobResult:
    """mlockall(MCL_CURRENT | MCL_FUTURE) through ctypes (needs CAP_IPC_LOCK or a large RLIMIT_MEMLOCK)."""
    try:
        libc = _libc()
    except OSError as exc:
        return KnobResult("lock_memory", True, False, f"cannot load libc: {exc}")
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        hint = " (grant LimitMEMLOCK=infinity in the systemd unit)" if err in (1, 12) else ""
        return KnobResult("lock_memory", True, False, f"mlockall: {os.strerror(err)}{hint}")
    return KnobResult("lock_memory", True, True, "mlockall(MCL_CURRENT | MCL_FUTURE)")


def unlock_memory() -> None:
    """munlockall(): undo :func:`lock_memory` (tests, shutdown)."""
    _libc().munlockall()


def freeze_gc() -> KnobResult:
    """gc.collect() then gc.freeze(): start-up objects go to the permanent generation."""
    gc.collect()
    gc.freeze()
    return KnobResult("freeze_gc", True, True, f"{gc.get_freeze_count()} objects frozen")


def apply_rt(cfg: RtConfig, include_gc: bool = False) -> RtReport:
    """Apply every configured knob to the calling thread and report each.

    ``include_gc`` also freezes the GC now (otherwise call :func:`freeze_gc` when start-up is over).
    Raises RtError when ``cfg.required`` and any requested knob failed (after trying all of them).
    """
    report = RtReport()
    if cfg.cpu_affinity is not None:
        report.results.append(set_affinity(cfg.cpu_affinity))
    else:
        report.results.append(KnobResult("cpu_affinity", False, True, "not configured (all CPUs)"))
    if cfg.lock_memory:
        report.results.append(lock_memory())
    else:
        report.results.append(KnobResult("lock_memory", False, True, "not configured"))
    if cfg.sched_fifo_priority is not None:
        report.results.append(set_fifo_priority(cfg.sched_fifo_priority))
    else:
        report.results.append(KnobResult("sched_fifo", False, True, "not configured (SCHED_OTHER)"))
    if include_gc and cfg.freeze_gc:
        report.results.append(freeze_gc())
    elif not cfg.freeze_gc:
        report.results.append(KnobResult("freeze_gc", False, True, "not configured"))
    if cfg.required and report.failures:
        raise RtError("required real-time settings failed: " + "; ".join(r.line() for r in report.failures))
    return report


def cpu_clock_step_s(max_wait_s: float = 0.05) -> float:
    """The step of this thread's CPU-time clock, s, measured by spinning until it moves twice (at most
    ``max_wait_s``; NaN if it did not move). About 1e-6 s on a normal kernel; 0.01 s in User-Mode Linux,
    whose CPU clocks advance by whole 10 ms ticks: CPU times per 20 ms period read there are tick samples
    (biased when the period is in phase with the tick), so the demo reports wall-time figures beside them.
    """
    steps: list[float] = []
    t_end = time.perf_counter() + max_wait_s
    last = time.thread_time()
    while len(steps) < 2 and time.perf_counter() < t_end:
        now = time.thread_time()
        if now != last:
            steps.append(now - last)
            last = now
    return max(steps) if len(steps) == 2 else math.nan


NUMERIC_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_numeric_threads(threads: int = 1) -> dict[str, Any]:
    """One BLAS/OpenMP thread in this process and every process it starts (part of :func:`prepare_process`).

    The MPC's matrices are small (at most 120 x 120): BLAS threads gain nothing on them and, on a loaded
    2-core machine, OpenBLAS threads spinning against each other made one 120 x 120 solve take 6-7 ms
    instead of ~0.2 ms (measured). The environment variables reach child processes (and numpy imported
    later); ``threadpoolctl`` limits the pools of libraries already loaded in this process, so it works
    after numpy has been imported too. Returns what was set (for the start-up report).
    """
    for name in NUMERIC_THREAD_VARIABLES:
        os.environ[name] = str(threads)
    threadpool_limits(limits=threads)
    pools = [{"api": p.get("internal_api"), "threads": p.get("num_threads")} for p in threadpool_info()]
    return {"threads": threads, "pools": pools}


M_TRIM_THRESHOLD = -1  # <malloc.h> mallopt parameters
M_MMAP_THRESHOLD = -3
HEAP_MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
"""Blocks below this come from the heap, not from a fresh ``mmap`` each (glibc's largest allowed value)."""
HEAP_TRIM_THRESHOLD_BYTES = 2**31 - 1
"""Free memory at the heap's top is given back to the system only above this (in effect never)."""


def keep_heap() -> KnobResult:
    """glibc's malloc keeps the memory it got: no ``mmap``/``munmap`` per large block, no trim of the heap.

    By default glibc serves a block above 128 KiB (a few of the MPC's arrays) with a fresh ``mmap`` and
    returns it on free, and trims the heap's top: the next cycle's arrays touch new pages again. Measured in
    a Test 4 run: 56 minor page faults per controller step while the event-triggered horizon shrank cycle by
    cycle (0 otherwise); each costs 0.23 ms in User-Mode Linux (2.0 us on the host), which turned 2.5 ms
    solves into 18-20 ms and safe-stopped the realtime run. The classic real-time set-up (with
    ``mlockall``): the heap grows to its peak once and stays. Applied to this process (``mallopt``) and,
    through ``GLIBC_TUNABLES``, to the processes it starts. Not glibc (musl, macOS): reported, no change.
    """
    tunables = (
        f"glibc.malloc.mmap_threshold={HEAP_MMAP_THRESHOLD_BYTES}"
        f":glibc.malloc.trim_threshold={HEAP_TRIM_THRESHOLD_BYTES}"
    )
    old = os.environ.get("GLIBC_TUNABLES", "")
    if tunables not in old:
        os.environ["GLIBC_TUNABLES"] = f"{old}:{tunables}" if old else tunables
    try:
        mallopt = _libc().mallopt
    except (OSError, AttributeError) as e:
        return KnobResult("keep_heap", True, False, f"no glibc mallopt ({e})")
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    ok = bool(mallopt(M_MMAP_THRESHOLD, HEAP_MMAP_THRESHOLD_BYTES)) and bool(
        mallopt(M_TRIM_THRESHOLD, HEAP_TRIM_THRESHOLD_BYTES)
    )
    detail = f"mmap threshold {HEAP_MMAP_THRESHOLD_BYTES >> 20} MiB, no trim" if ok else "mallopt refused"
    return KnobResult("keep_heap", True, ok, detail)


def prepare_process(threads: int = 1) -> dict[str, Any]:
    """The set-up of every process of the project (each command, the plant side, trace tap, sweep worker),
    once at start-up: one BLAS thread (:func:`limit_numeric_threads`) and a heap that keeps its memory
    (:func:`keep_heap`). Returns what was set (for the start-up report)."""
    report = limit_numeric_threads(threads)
    report["heap"] = keep_heap().line()
    return report
