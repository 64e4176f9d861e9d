"""Run telemetry from the gateway's cycle records: an MCAP file for Foxglove and a wide CSV for PlotJuggler.

``Telemetry`` is a gateway hook (``gateway.add_hook(telemetry)``, docs/service.md): it consumes each
``CycleRecord`` (service.record) and nothing of the gateway's working state. The control loop only puts
the (immutable) record on a bounded queue; a writer thread turns it into messages and rows, so a slow
disk never delays a cycle (records that find the queue full are counted in ``dropped``, never block).

- ``DIR/telemetry.mcap`` (hil_gateway.traces.mcap_writer): the pose as foxglove.LocationFix and a
  foxglove.FrameTransform world -> base_link, obstacles as foxglove.SceneUpdate cubes, wheel torques,
  cylinder set-points and positions, tracking errors, Gamma and behaviour, solve time, bus health.
- ``DIR/telemetry.csv``: one row per cycle, one column per signal (``signal_columns``), the cycle clock
  ``t_s`` first (PlotJuggler's "CSV" loader: pick ``t_s`` or ``mission_t_s`` as the time column);
  unknown values (nan) are empty cells.
"""

from __future__ import annotations

import csv
import math
import queue
import threading
from collections import Counter
from pathlib import Path

import numpy as np

from hil_gateway.model.dynamics import STATE_NAMES
from hil_gateway.service.record import CycleRecord
from hil_gateway.traces.mcap_writer import McapTelemetryWriter
from hil_gateway.world.scenario import Scenario

MCAP_NAME = "telemetry.mcap"
CSV_NAME = "telemetry.csv"
QUEUE_RECORDS = 4096  # records the writer thread may fall behind by before new ones are dropped

# the estimate's units by state name (model.dynamics.STATE_NAMES)
_STATE_UNITS = {"X": "m", "Y": "m", "psi": "rad", "vx": "mps", "vy": "mps", "r": "radps"}


def _state_column(name: str) -> str:
    unit = _STATE_UNITS.get(name, "radps")  # w1..w4: wheel speeds
    return f"x_{name}_{unit}"


def signal_columns() -> list[str]:
    """The wide CSV's columns, in order (fixed for every run; SI units in the names)."""
    cols = ["t_s", "mission_t_s", "cycle", "mode", "running"]
    cols += [_state_column(n) for n in STATE_NAMES]
    cols += [f"torque_w{w}_nm" for w in range(1, 5)]
    cols += ["error_x_m", "error_y_m", "error_yaw_rad", "gamma", "behaviour", "solve_s", "solver_ok"]
    cols += ["track_set_m", "track_m", "body_raise_set_m", "body_raise_m"]
    for leg in range(1, 5):
        for cyl in range(1, 7):
            cols += [f"leg{leg}_cyl{cyl}_target_m", f"leg{leg}_cyl{cyl}_position_m"]
    cols += ["frames", "frame_errors", "deadline_misses", "late_s", "feedback_to_command_s"]
    cols += ["obstacles_accepted", "obstacle_rejects"]
    return cols


def record_signals(rec: CycleRecord) -> dict[str, object]:
    """One cycle as named signals (the wide CSV's row; nan where a value is not known)."""
    row: dict[str, object] = {
        "t_s": rec.t_s,
        "mission_t_s": rec.mission_t_s,
        "cycle": rec.cycle,
        "mode": rec.mode.value,
        "running": int(rec.mode.value == "running"),
    }
    x = np.asarray(rec.x, dtype=float)
    row.update({_state_column(n): float(x[k]) for k, n in enumerate(STATE_NAMES)})
    row.update({f"torque_w{w}_nm": float(rec.torque_nm[w - 1]) for w in range(1, 5)})
    e = np.asarray(rec.tracking_error, dtype=float)
    row.update({"error_x_m": e[0], "error_y_m": e[1], "error_yaw_rad": e[2]})
    cmd = rec.command
    row.update(
        {
            "gamma": rec.gamma,
            "behaviour": rec.behaviour,
            "solve_s": rec.solve_s,
            "solver_ok": int(rec.solver_ok),
            "track_set_m": float(cmd.track_m) if cmd is not None else math.nan,
            "track_m": rec.track_m,
            "body_raise_set_m": float(cmd.body_raise_m) if cmd is not None else math.nan,
            "body_raise_m": rec.body_raise_m,
        }
    )
    for leg in range(1, 5):
        for cyl in range(1, 7):
            row[f"leg{leg}_cyl{cyl}_target_m"] = float(rec.cylinder_target_m[leg - 1, cyl - 1])
            row[f"leg{leg}_cyl{cyl}_position_m"] = float(rec.cylinder_position_m[leg - 1, cyl - 1])
    row.update(
        {
            "frames": rec.frames,
            "frame_errors": sum(rec.frame_errors.values()),
            "deadline_misses": rec.deadline_misses,
            "late_s": rec.late_s,
            "feedback_to_command_s": (
                rec.feedback_to_command_s if rec.feedback_to_command_s is not None else math.nan
            ),
            "obstacles_accepted": len(rec.accepted_obstacles),
            "obstacle_rejects": len(rec.obstacle_rejects),
        }
    )
    return row


class WideCsv:
    """The wide CSV: ``add(record)`` writes one row (columns ``signal_columns``); ``close`` flushes."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._file = self.path.open("w", newline="")
        self._columns = signal_columns()
        self._writer = csv.DictWriter(self._file, fieldnames=self._columns)
        self._writer.writeheader()
        self.rows = 0

    def add(self, rec: CycleRecord) -> None:
        row = {
            k: ("" if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in record_signals(rec).items()
        }
        self._writer.writerow(row)  # unknown values (nan) as empty cells: PlotJuggler skips them
        self.rows += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


class Telemetry:
    """Gateway hook writing ``DIR/telemetry.mcap`` and ``DIR/telemetry.csv`` from the cycle records.

    Args:
        out_dir: output folder (created).
        scenario: the run's scenario: the WGS-84 origin of the local frame (LocationFix) and the path
            (obstacles from path coordinates to the world frame; the path drawn once).
        mcap, csv: write that file.
        background: write in a thread (the control loop only enqueues); False writes in the hook.

    Attributes:
        written: records written; dropped: records the full queue refused; errors: write errors per
            reason (exception type; the writer keeps going with the next record).
    """

    def __init__(
        self,
        out_dir: Path,
        scenario: Scenario,
        *,
        mcap: bool = True,
        csv: bool = True,
        background: bool = True,
    ) -> None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.mcap_path = out / MCAP_NAME if mcap else None
        self.csv_path = out / CSV_NAME if csv else None
        self._mcap = McapTelemetryWriter(self.mcap_path, scenario) if mcap else None
        self._csv = WideCsv(self.csv_path) if csv else None
        self.written = 0
        self.dropped = 0
        self.errors: Counter = Counter()
        self._queue: queue.Queue[CycleRecord | None] | None = None
        self._thread: threading.Thread | None = None
        if background:
            self._queue = queue.Queue(maxsize=QUEUE_RECORDS)
            self._thread = threading.Thread(target=self._drain, name="telemetry", daemon=True)
            self._thread.start()

    def __call__(self, rec: CycleRecord) -> None:
        """The hook: quick, never raises."""
        if self._queue is None:
            self._write(rec)
            return
        try:
            self._queue.put_nowait(rec)
        except queue.Full:
            self.dropped += 1

    def _write(self, rec: CycleRecord) -> None:
        for sink in (self._mcap, self._csv):
            if sink is None:
                continue
            try:
                sink.add(rec)
            except Exception as exc:  # noqa: BLE001 - telemetry must never stop the run; counted
                self.errors[type(exc).__name__] += 1
        self.written += 1

    def _drain(self) -> None:
        assert self._queue is not None
        while (rec := self._queue.get()) is not None:
            self._write(rec)

    def close(self) -> None:
        """Write what is queued and finish both files (the MCAP summary and index). Idempotent."""
        if self._thread is not None and self._queue is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        for sink in (self._mcap, self._csv):
            if sink is not None:
                try:
                    sink.close()
                except Exception as exc:  # noqa: BLE001 - a failing disk at the end: counted, reported
                    self.errors[type(exc).__name__] += 1

    def summary(self) -> dict:
        """For the run's metrics: files, records written, dropped, errors per reason."""
        return {
            "mcap": self.mcap_path.name if self.mcap_path is not None else None,
            "csv": self.csv_path.name if self.csv_path is not None else None,
            "records": self.written,
            "dropped": self.dropped,
            "errors": dict(self.errors),
        }
