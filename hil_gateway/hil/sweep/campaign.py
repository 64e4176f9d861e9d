"""Running a sweep: tasks to an engine, results streamed to DIR/runs.jsonl, resume, rerun of one seed.

Output folder::

    DIR/sweep.json          the sweep as run (sweep-file form; --resume and --rerun read it)
    DIR/runs.jsonl          one line per finished run, appended and fsync'ed as each run finishes
    DIR/runs/<run id>/      the run's metrics.json, run_log.npz (and plots with run_plots)
    DIR/summary.json        per scenario x settings cell (hil.sweep.summary)
    DIR/report/             error distributions, the worst runs' plots, settings table and chart
    DIR/rerun/<run id>/     what --rerun wrote

A run is finished when its line is in runs.jsonl (failed runs included: their error is their result).
A crash or Ctrl-C loses at most the runs in flight; a line cut short by a crash is dropped on resume.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from hil_gateway.errors import HilError
from hil_gateway.hil.sweep.engines import LocalEngine, RayEngine
from hil_gateway.hil.sweep.spec import RunTask, SweepSpec, expand_tasks, spec_from_dict
from hil_gateway.hil.sweep.summary import write_report
from hil_gateway.hil.sweep.task import STATUS_OK, TIMING_KEYS, TIMING_METRICS, failed_record, run_task

RUNS_FILE = "runs.jsonl"
SPEC_FILE = "sweep.json"
RUNS_DIR = "runs"
RERUN_DIR = "rerun"


class SweepError(HilError, RuntimeError):
    """A sweep cannot start or go on (output folder in use, resume of another sweep, unknown seed)."""


def _clean(v: Any) -> Any:
    """JSON-safe: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, Mapping):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, str | bytes):
        return _clean(v.item())
    return v


def _normalised(v: Any) -> Any:
    """``v`` as it reads back from JSON (to compare inputs with recorded ones)."""
    return json.loads(json.dumps(_clean(v), sort_keys=True))


class RunStore:
    """DIR/runs.jsonl: load the finished runs, append one record per line (flushed and fsync'ed)."""

    def __init__(self, out: Path) -> None:
        self.path = Path(out) / RUNS_FILE
        self.dropped_partial = False

    def load(self) -> dict[str, dict]:
        """Finished runs by run id (a later line wins); drops an unterminated last line (a crash)."""
        if not self.path.exists():
            return {}
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            with open(self.path, "r+b") as f:
                f.truncate(cut)
            data = data[:cut]
            self.dropped_partial = True
        out: dict[str, dict] = {}
        for i, line in enumerate(data.decode().splitlines(), start=1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                out[rec["run_id"]] = rec
            except (ValueError, KeyError, TypeError) as e:
                raise SweepError(f"{self.path}:{i}: not a run record: {e}") from e
        return out

    def append(self, record: Mapping[str, Any]) -> None:
        line = json.dumps(_clean(record), sort_keys=True) + "\n"
        with open(self.path, "a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())


class SweepProgress:
    """``sweep: 5/8 runs done (2 resumed), 1 failed, 0:01:02 elapsed, ETA 0:00:40`` on stderr.

    Redrawn in place on a terminal; one line per finished run otherwise (logs, CI).
    """

    def __init__(self, total: int, resumed: int, failed: int = 0, stream: TextIO | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total, self.resumed, self.failed = total, resumed, failed
        self.done_now = 0
        self.t0 = time.monotonic()

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        done = self.resumed + self.done_now
        remaining = self.total - done
        if self.done_now and remaining:
            eta = _hms(elapsed / self.done_now * remaining)
        else:
            eta = "0:00:00" if not remaining else "-"
        resumed = f" ({self.resumed} resumed)" if self.resumed else ""
        return (
            f"sweep: {done}/{self.total} runs done{resumed}, {self.failed} failed, "
            f"{_hms(elapsed)} elapsed, ETA {eta}"
        )

    def update(self, record: Mapping[str, Any]) -> None:
        self.done_now += 1
        if record.get("status") != STATUS_OK:
            self.failed += 1
        self.draw()

    def draw(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + "\033[K")
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


@dataclass
class SweepOutcome:
    """What ``run_sweep`` did."""

    tasks: list[RunTask]
    records: dict[str, dict]
    ran: int
    skipped: int
    interrupted: bool
    summary: dict[str, Any] | None
    wall_s: float


def write_run_files(out: Path, run_id: str, files: Mapping[str, bytes], folder: str = RUNS_DIR) -> Path:
    """Write a run's files under DIR/<folder>/<run id>/ (replacing an older attempt's)."""
    d = Path(out) / folder / run_id
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    for name, data in files.items():
        p = d / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return d


def run_sweep(
    spec: SweepSpec,
    out: Path,
    engine: LocalEngine | RayEngine,
    resume: bool = False,
    progress_stream: TextIO | None = None,
    plots: bool = True,
) -> SweepOutcome:
    """Run the sweep's unfinished runs on ``engine``; write runs.jsonl, the run folders and the report.

    Without ``resume`` the folder must hold no runs. With it, runs already in runs.jsonl are skipped;
    a recorded run whose inputs differ from the sweep's run of the same id is an error (the sweep
    changed). Ctrl-C stops the workers, keeps what finished and writes the report of it
    (``interrupted`` in the outcome).
    """
    t0 = time.monotonic()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    store = RunStore(out)
    tasks = expand_tasks(spec)
    records = store.load()
    if records and not resume:
        raise SweepError(
            f"{out} already holds a sweep ({len(records)} runs in {RUNS_FILE}): pass --resume to complete "
            "it, or choose another --out"
        )
    by_id = {t.run_id: t for t in tasks}
    for rid, rec in records.items():
        t = by_id.get(rid)
        if t is not None and _normalised(rec.get("inputs")) != _normalised(t.inputs()):
            raise SweepError(
                f"{out / RUNS_FILE}: run {rid} was made with other inputs than this sweep's run of that id "
                "(the sweep file or flags changed); use another --out"
            )
    (out / SPEC_FILE).write_text(json.dumps(_clean(spec.to_dict()), indent=2) + "\n")
    todo = [t for t in tasks if t.run_id not in records]
    failed_before = sum(
        1 for t in tasks if t.run_id in records and records[t.run_id].get("status") != STATUS_OK
    )
    progress = SweepProgress(len(tasks), len(tasks) - len(todo), failed_before, progress_stream)
    interrupted = False
    ran = 0
    results = engine.run(run_task, todo)
    try:
        for task, outcome, error in results:
            if outcome is None:
                rec, files = failed_record(task, error or "no result"), {}
            else:
                rec, files = outcome["record"], outcome["files"]
            if files:
                write_run_files(out, task.run_id, files)
            store.append(rec)
            records[task.run_id] = rec
            ran += 1
            progress.update(rec)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        results.close()
        progress.close()
    summary = write_report(spec, tasks, records, out, plots=plots)
    return SweepOutcome(
        tasks=tasks,
        records={t.run_id: records[t.run_id] for t in tasks if t.run_id in records},
        ran=ran,
        skipped=len(tasks) - len(todo),
        interrupted=interrupted,
        summary=summary,
        wall_s=time.monotonic() - t0,
    )


def load_saved_spec(out: Path) -> SweepSpec:
    """The sweep saved in DIR/sweep.json."""
    p = Path(out) / SPEC_FILE
    try:
        doc = json.loads(p.read_text())
    except OSError as e:
        raise SweepError(f"{p}: cannot read ({e}): is {out} a sweep's output folder?") from e
    except ValueError as e:
        raise SweepError(f"{p}: not valid JSON: {e}") from e
    return spec_from_dict(doc, src=str(p))


def comparable(record: Mapping[str, Any]) -> dict[str, Any]:
    """The part of a record that only its inputs determine (drops wall-clock figures, host, pid)."""
    rec = {k: v for k, v in record.items() if k not in TIMING_KEYS and k != "traceback"}
    if rec.get("metrics"):
        rec["metrics"] = {k: v for k, v in rec["metrics"].items() if k not in TIMING_METRICS}
    return _normalised(rec)


@dataclass
class RerunResult:
    """One rerun: the new record, the recorded one (None if the run had not finished) and the diffs."""

    task: RunTask
    record: dict[str, Any]
    recorded: dict[str, Any] | None
    folder: Path
    differences: list[str]


def rerun(
    out: Path, seed: int, scenario: str | None = None, settings_label: str | None = None
) -> list[RerunResult]:
    """Rerun, in this process and with plots, every run of the sweep in ``out`` that has seed ``seed``
    (narrowed to a scenario and a settings label if given); files go to DIR/rerun/<run id>/.

    ``differences`` lists the metrics that differ from the recorded run, wall-clock figures aside
    (empty: the run reproduced).
    """
    out = Path(out)
    spec = load_saved_spec(out)
    tasks = expand_tasks(spec)
    chosen = [
        t
        for t in tasks
        if t.seed == seed
        and (scenario is None or t.scenario_label == scenario)
        and (settings_label is None or t.settings_label == settings_label)
    ]
    if not chosen:
        seeds = sorted({t.seed for t in tasks})
        raise SweepError(f"{out}: no run with seed {seed} (and the filters given); seeds: {seeds[:20]}")
    recorded = RunStore(out).load()
    results = []
    for t in chosen:
        outcome = run_task(dataclasses.replace(t, plots=True))
        folder = write_run_files(out, t.run_id, outcome["files"], folder=RERUN_DIR)
        new = outcome["record"]
        old = recorded.get(t.run_id)
        diffs: list[str] = []
        if old is not None:
            a, b = comparable(old), comparable(new)
            if a.get("status") != b.get("status"):
                diffs.append(f"status {a.get('status')} -> {b.get('status')}")
            ma, mb = a.get("metrics") or {}, b.get("metrics") or {}
            diffs += [
                f"{k}: {ma.get(k)!r} -> {mb.get(k)!r}"
                for k in sorted(set(ma) | set(mb))
                if ma.get(k) != mb.get(k)
            ]
        results.append(RerunResult(t, new, old, folder, diffs))
    return results
