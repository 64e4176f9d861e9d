"""The gateway's status: the JSON message on bitnaza/gateway/status and the CAN status frame's Mode.

docs/service.md, "Status message". Pure functions of what the gateway's parts report.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from hil_gateway.control.types import ControlCommand
from hil_gateway.perception.obstacles import ObstacleTable
from hil_gateway.service.cia402_master import Cia402Master
from hil_gateway.service.supervisor import Mode, Supervisor

SCHEMA_VERSION = 1


def status_mode(mode: Mode, all_enabled: bool, stop_reasons: Sequence[str]) -> str:
    """Supervisor mode -> GATEWAY_STATUS Mode enumeration."""
    if mode is Mode.RUNNING:
        return "running"
    if mode is Mode.STARTING:
        return "ready" if all_enabled else "init"
    if mode is Mode.SAFE_STOP:
        return "fault" if any(r.startswith("fault:") for r in stop_reasons) else "stopped"
    return "stopped"


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def status_message(
    *,
    t_s: float,
    mission_t_s: float,
    stamp_clock_s: float,
    s_m: float | None,
    cycle: int,
    supervisor: Supervisor,
    command: ControlCommand | None,
    deadline_misses: int,
    frame_errors: dict[str, Any],
    obstacles: ObstacleTable,
    master: Cia402Master,
    can_monitor: dict[str, Any] | None = None,
    inbox_drops: dict[str, dict[str, int]] | None = None,
    commands: dict[str, Any] | None = None,
    handling_errors: dict[str, int] | None = None,
) -> dict:
    """The status message (schema version 1).

    Args:
        t_s: service clock, s. mission_t_s: mission time, s. stamp_clock_s: the obstacle stamp clock at
        the latest poll, s. s_m: robot arc length, m (None before the first INS frame). cycle: cycles run.
        command: the latest controller command (None before the first). frame_errors: codec drops per
        reason. can_monitor: ``CanMonitor.summary()``. inbox_drops: zenoh inbox -> reason -> messages not
        stored. commands: ``CommandLog.summary()``. handling_errors: frames / messages whose handling
        failed (counted, dropped), per reason, with the bus errors.
    """
    err = command.tracking_error if command is not None else np.full(3, np.nan)
    return {
        "schema_version": SCHEMA_VERSION,
        "t_s": t_s,
        "mission_t_s": mission_t_s,
        "stamp_clock_s": stamp_clock_s,
        "s_m": s_m,
        "cycle": cycle,
        "mode": supervisor.mode.value,
        "causes": list(supervisor.causes),
        "stop_reasons": list(supervisor.stop_reasons),
        "safe_stops": supervisor.safe_stops,
        "gamma": int(command.gamma) if command is not None else 0,
        "behaviour": command.behaviour if command is not None else "",
        "tracking_error": {
            "x_m": _finite(err[0]),
            "y_m": _finite(err[1]),
            "yaw_deg": _finite(math.degrees(err[2])) if math.isfinite(err[2]) else None,
        },
        "solve_ms": float(command.solve_s) * 1e3 if command is not None else None,
        "solver_ok": bool(command.solver_ok) if command is not None else None,
        "deadline_misses": int(deadline_misses),
        "frame_errors": dict(frame_errors),
        "obstacle_rejects": dict(obstacles.rejected),
        "obstacles_accepted": obstacles.accepted,
        "obstacles_rate_limited": obstacles.rate_limited,
        "perception_alive": obstacles.perception_alive,
        "inbox_dropped": dict(inbox_drops or {}),
        "nodes_enabled": master.all_enabled,
        "faulted_nodes": master.faulted,
        "statuswords_masked": dict(master.masked),
        "can_monitor": dict(can_monitor or {}),
        "commands": dict(commands or {}),
        "handling_errors": dict(handling_errors or {}),
    }


def handling_errors(gw: Any) -> dict[str, int]:
    """A ``Gateway``'s failures counted and survived, per reason: frame handling, leg kinematics, bus
    send/receive, encoder refusals, bad commands."""
    parts = (gw.feedback.errors, gw.commands.errors, getattr(gw.buses, "errors", {}), gw.intake.errors)
    return {k: int(v) for part in parts for k, v in part.items()}


def frame_errors(gw: Any) -> int:
    """A ``Gateway``'s total frames the codec dropped, plus encoder refusals."""
    return int(sum(gw.codec.errors.values()) + gw.commands.errors["encode"])


def gateway_status(gw: Any) -> dict:
    """``status_message`` of a ``service.gateway.Gateway``'s parts (its clock, mission, intake, ...)."""
    return status_message(
        t_s=gw.now_s,
        mission_t_s=gw.mission.t_s,
        stamp_clock_s=gw.intake.now_s,
        s_m=gw.mission.robot_s_m(gw.estimator),
        cycle=gw.cycles,
        supervisor=gw.supervisor,
        command=gw.last_command,
        deadline_misses=gw.last_tick.deadline_misses,
        frame_errors=gw.codec.errors,
        obstacles=gw.obstacles,
        master=gw.master,
        can_monitor=gw.feedback.monitor.summary(),
        inbox_drops=gw.intake.inbox_drops(),
        commands=gw.intake.command_log.summary(),
        handling_errors=handling_errors(gw),
    )
