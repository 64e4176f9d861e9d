"""Where a sweep's runs execute: a local pool of worker processes (default) or a Ray cluster.

Both engines take the same task function (``task.run_task``) and a list of tasks and yield
``(task, outcome, error)`` as runs finish, in completion order: ``outcome`` is what the task function
returned, or None with ``error`` saying why there is none (a worker process that died, a Ray error).
Closing the iterator (Ctrl-C in the caller) stops the workers.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection
import os
import signal
import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hil_gateway
import plant_emulator
from hil_gateway.errors import HilError

TaskFn = Callable[[Any], Any]
Result = tuple[Any, Any, str | None]


class EngineError(HilError, RuntimeError):
    """An engine cannot start (Ray missing, cluster unreachable)."""


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _worker_main(fn: TaskFn, conn: multiprocessing.connection.Connection) -> None:
    """A pool worker: run each task received on ``conn`` and send back its result; None ends it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        conn.send(fn(task))


@dataclass
class _Worker:
    process: Any
    conn: multiprocessing.connection.Connection
    task: Any = None


@dataclass
class LocalEngine:
    """A pool of worker processes on this machine, one task at a time per worker.

    Attributes:
        workers: number of processes (None: one per core).
        start_method: "forkserver" (default on Linux: workers fork from a server that has imported
            the task's modules once) or "spawn"; never "fork" (the parent may hold threads and solvers).
        preload: modules the fork server imports before forking the workers.

    A worker that dies (a crash in native code, the OOM killer) costs its run only: the run is
    reported with the exit code and a new worker takes the next task.
    """

    workers: int | None = None
    start_method: str | None = None
    preload: list[str] = field(default_factory=lambda: ["hil_gateway.hil.sweep.task"])

    def _context(self):
        method = self.start_method or ("forkserver" if sys.platform.startswith("linux") else "spawn")
        if method not in ("forkserver", "spawn"):
            raise EngineError(f"start method must be 'forkserver' or 'spawn', got {method!r}")
        ctx = mp.get_context(method)
        if method == "forkserver":
            ctx.set_forkserver_preload(self.preload)
        return ctx

    def _start(self, ctx, fn: TaskFn) -> _Worker:
        parent, child = ctx.Pipe()
        p = ctx.Process(target=_worker_main, args=(fn, child), daemon=True, name="hil-sweep-worker")
        p.start()
        child.close()
        return _Worker(p, parent)

    def run(self, fn: TaskFn, tasks: Iterable[Any]) -> Iterator[Result]:
        """Run ``fn`` on every task; yield (task, outcome, error) as each finishes."""
        pending = deque(tasks)
        if not pending:
            return
        ctx = self._context()
        n = min(self.workers or default_workers(), len(pending))
        workers = [self._start(ctx, fn) for _ in range(n)]
        try:
            while pending or any(w.task is not None for w in workers):
                for i, w in enumerate(workers):
                    while w.task is None and pending:
                        w.task = pending.popleft()
                        try:
                            w.conn.send(w.task)
                        except (BrokenPipeError, OSError):  # died while idle: replace it, resend
                            pending.appendleft(w.task)
                            self._stop(w, force=True)
                            w = workers[i] = self._start(ctx, fn)
                busy = [w for w in workers if w.task is not None]
                ready = set(
                    multiprocessing.connection.wait(
                        [w.conn for w in busy] + [w.process.sentinel for w in busy]
                    )
                )
                for i, w in enumerate(workers):
                    if w.task is None or not (w.conn in ready or w.process.sentinel in ready):
                        continue
                    task, w.task = w.task, None
                    outcome, error = None, None
                    try:
                        if w.conn.poll():
                            outcome = w.conn.recv()
                        else:
                            raise EOFError
                    except (EOFError, OSError):
                        w.process.join(timeout=5.0)
                        error = (
                            f"worker process died (exit code {w.process.exitcode}) while running this task"
                        )
                        self._stop(w, force=True)
                        workers[i] = self._start(ctx, fn)
                    yield task, outcome, error
        finally:
            for w in workers:
                self._stop(w, force=w.task is not None)

    @staticmethod
    def _stop(w: _Worker, force: bool) -> None:
        if not force:
            try:
                w.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            w.process.join(timeout=5.0)
        if w.process.is_alive():
            w.process.terminate()
            w.process.join(timeout=5.0)
        w.conn.close()


@dataclass
class RayEngine:
    """Runs each task as a Ray task (num_cpus=1).

    Attributes:
        address: a cluster ("auto", "HOST:PORT", "ray://HOST:10001"); None: the Ray this process has
            already initialised, else a new local Ray on this machine (no dashboard).
        workers: CPUs of a new local Ray (None: all cores).
        ship_code: send this checkout's hil_gateway and plant_emulator packages with the job
            (runtime_env py_modules), for a cluster whose nodes have the dependencies but not this
            version of the code.

    Ray retries a task whose worker died (system failures) as it does by default; an exception in a
    run is not retried: the task function records it.
    """

    address: str | None = None
    workers: int | None = None
    ship_code: bool = False

    def run(self, fn: TaskFn, tasks: Iterable[Any]) -> Iterator[Result]:
        """Submit every task; yield (task, outcome, error) as each finishes."""
        try:
            import ray  # optional dependency: pip install 'hil-gateway[ray]'
        except ImportError as e:
            raise EngineError("the ray engine needs Ray: pip install 'hil-gateway[ray]'") from e
        tasks = list(tasks)
        if not tasks:
            return
        started = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {}
            if self.address is None:
                kwargs.update(num_cpus=self.workers, include_dashboard=False)
            else:
                kwargs["address"] = self.address
            if self.ship_code:
                kwargs["runtime_env"] = {
                    "py_modules": [str(Path(m.__file__).parent) for m in (hil_gateway, plant_emulator)]
                }
            try:
                ray.init(**kwargs)
            except (ConnectionError, RuntimeError, ValueError) as e:
                raise EngineError(f"cannot start or reach Ray ({self.address or 'local'}): {e}") from e
            started = True
        remote = ray.remote(num_cpus=1)(fn)
        refs = {remote.remote(t): t for t in tasks}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    task = refs.pop(ref)
                    try:
                        outcome = ray.get(ref)
                    except Exception as e:  # a worker or node lost, a task that could not run
                        yield task, None, f"{type(e).__name__}: {e}"
                    else:
                        yield task, outcome, None
        finally:
            for ref in refs:
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # already finished or gone
                    pass
            if started:
                ray.shutdown()


def make_engine(
    name: str, workers: int | None = None, address: str | None = None, ship_code: bool = False
) -> LocalEngine | RayEngine:
    """``local`` or ``ray`` (EngineError otherwise)."""
    if name == "local":
        if address is not None:
            raise EngineError("--address is for the ray engine")
        return LocalEngine(workers=workers)
    if name == "ray":
        return RayEngine(address=address, workers=workers, ship_code=ship_code)
    raise EngineError(f"unknown engine {name!r}; known: local, ray")
