"""Re-run the gateway's controller offline on a recorded trace; compare its commands with the recorded ones.

Open loop: the trace is cut into control cycles at the gateway's SYNC frames (on the first SYNC bus). The
frames the plant sent in a cycle (drives, cylinders, INS, heartbeats) are fed, in recorded order, to a fresh
:class:`hil_gateway.service.gateway.Gateway` built exactly as the service builds it (same codec, state
estimator, CiA 402 master, supervisor and EventMpcController), through a replay bus instead of CAN. What
that gateway sends in the cycle (torque RPDOs, cylinder RPDOs, status) is decoded with the same codec and
compared with what the recorded gateway sent in the same cycle.

Reported per signal: the largest absolute difference over the run (torques N m, cylinder positions m,
Gamma and behaviour as mismatch counts). The check fails when a difference exceeds its tolerance.

Obstacle events arrive over zenoh, not CAN, so they are not in a CAN trace: the demo records the events its
gateway accepted in ``obstacle_events.jsonl`` next to the trace (``hil_gateway.traces.obstacle_log``) and the
replay feeds each into the replayed gateway's obstacle inbox at the cycle it arrived in
(``ReplayPerception``), so it goes through the live path (``poll_zenoh`` -> ``ObstacleTable`` ->
``controller.step``). ``perception_required`` is set to "never" (no perception liveliness in a replay); a run
replayed without its events file diverges from the first event on. The recorded cycle clock: lockstep
runs use k * period; realtime runs the deadline grid of the recorded SYNC times (SYNC time since the
first, rounded to whole periods; not tested on a realtime run yet). Only the cycles up to the last one in
which the recorded gateway reported mode ``running`` are compared: the shutdown ramp after it is requested
from outside (end of mission, SIGTERM), which a trace does not show.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import can

from hil_gateway.service.record import CycleRecord
from hil_gateway.service.scheduler import CycleTick

GATEWAY_KINDS = ("drive_command", "cylinder_command", "gateway_status", "sync", "nmt")
PLANT_KINDS = (
    "drive_status",
    "drive_motion",
    "cylinder_status",
    "heartbeat",
    "emcy",
    "ins_pva",
    "gnss_position",
    "gnss_cog_sog",
)


@dataclass
class RecordedCycle:
    """One control cycle of a trace.

    Attributes:
        t_s: timestamp of the cycle's SYNC in the trace, s.
        feedback: (bus, frame) the plant sent, in order, that the gateway read in this cycle.
        commands: {signal: value} the recorded gateway sent this cycle (decoded, SI units).
    """

    t_s: float
    feedback: list[tuple[str, can.Message]] = field(default_factory=list)
    commands: dict[str, float | str] = field(default_factory=dict)


def command_signals(decoded: Any) -> dict[str, float | str]:
    """Compared signals of a gateway frame: torque per drive, position per cylinder, Gamma, behaviour."""
    k, dev, sig = decoded.kind, decoded.device, decoded.signals
    if k == "drive_command":
        return {f"{dev}.torque_nm": float(sig["torque_nm"])}
    if k == "cylinder_command":
        return {f"{dev}.position_m": float(sig["position_m"])}
    if k == "gateway_status":
        return {
            "gateway.mode": str(sig["mode"]),
            "gateway.gamma": float(sig["gamma"]),
            "gateway.behaviour": str(sig["behaviour"]),
        }
    return {}


def split_cycles(
    frames: Iterable[can.Message], codec: Any, channel_map: Any, sync_bus: str, progress: Any = None
) -> list[RecordedCycle]:
    """Cut a trace into cycles at each SYNC on ``sync_bus``.

    Plant frames recorded after the gateway's first command of a cycle are read by the gateway only in the
    next cycle, so they go into the next cycle's feedback.
    """
    cycles: list[RecordedCycle] = []
    pending: list[tuple[str, can.Message]] = []
    commanded = False
    for msg in frames:
        if progress is not None:
            progress.update()
        bus = channel_map(msg.channel)
        d = codec.decode(msg, bus)
        kind = d.kind if d is not None else None
        if kind == "sync" and bus == sync_bus:
            cycles.append(RecordedCycle(t_s=float(msg.timestamp), feedback=pending))
            pending = []
            commanded = False
            continue
        if kind in ("drive_command", "cylinder_command", "gateway_status"):
            if cycles:
                cycles[-1].commands.update(command_signals(d))
                commanded = True
            continue
        if kind in ("sync", "nmt"):
            continue
        # a plant frame (or a fast-packet piece, or a frame the codec dropped: the gateway read those too)
        if cycles and not commanded:
            cycles[-1].feedback.append((bus, msg))
        else:
            pending.append((bus, msg))
    return cycles


class ReplayBuses:
    """The gateway's BusSet on a recorded cycle: ``recv`` gives its feedback, ``send`` keeps what is sent."""

    def __init__(self) -> None:
        self._queue: list[tuple[str, can.Message]] = []
        self.sent: list[tuple[str, can.Message]] = []

    def load(self, feedback: list[tuple[str, can.Message]]) -> None:
        """Queue a cycle's feedback behind what the gateway left unread (as a socket buffer keeps it)."""
        self._queue.extend(feedback)
        self.sent = []

    def recv(self, timeout_s: float | None = 0.0) -> tuple[str, can.Message] | None:
        return self._queue.pop(0) if self._queue else None

    def send(self, bus_name: str, msgs: can.Message | Iterable[can.Message]) -> int:
        items = [msgs] if isinstance(msgs, can.Message) else list(msgs)
        self.sent.extend((bus_name, m) for m in items)
        return len(items)


@dataclass
class RecordTally:
    """Counts over the replayed gateway's cycle records (a gateway hook: ``gateway.add_hook(tally)``)."""

    cycles: int = 0
    obstacles_accepted: int = 0
    obstacle_rejects: Counter = field(default_factory=Counter)

    def __call__(self, record: CycleRecord) -> None:
        self.cycles += 1
        self.obstacles_accepted += len(record.accepted_obstacles)
        self.obstacle_rejects.update(record.obstacle_rejects)


@dataclass
class SignalDiff:
    """Largest difference of one signal: numeric (max |a - b|) or categorical (count of mismatches)."""

    name: str
    max_abs: float = 0.0
    mismatches: int = 0
    compared: int = 0
    missing: int = 0
    worst_cycle: int | None = None


@dataclass
class ReplayResult:
    """Per-signal differences and counts of a replay."""

    cycles: int
    diffs: dict[str, SignalDiff]
    controller: str
    warnings: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Tolerances:
    """Largest accepted differences: torque N m, cylinder position m, categorical mismatches (count).

    The replay is deterministic (same code, same inputs: bit-identical commands); the defaults of
    :func:`default_tolerances` allow 1.5 quantization steps of the frames, so that one rounding flip from
    float noise on another machine passes and anything larger fails.
    """

    torque_nm: float
    position_m: float
    mismatches: int = 0


def default_tolerances(can_cfg: Any, steps: float = 1.5) -> Tolerances:
    """``steps`` frame quantization steps: torque 1 per mille of the rated torque, position 1 increment."""
    return Tolerances(
        torque_nm=steps * can_cfg.drives.rated_torque_nm / 1000.0,
        position_m=steps / can_cfg.cylinders.increments_per_m,
    )


def exceeds(diff: SignalDiff, tol: Tolerances) -> bool:
    if diff.name.endswith(".torque_nm"):
        return diff.max_abs > tol.torque_nm or diff.missing > 0
    if diff.name.endswith(".position_m"):
        return diff.max_abs > tol.position_m or diff.missing > 0
    return diff.mismatches > tol.mismatches or diff.missing > 0


def _compare(
    rec: dict[str, float | str], rep: dict[str, float | str], k: int, diffs: dict[str, SignalDiff]
) -> None:
    for name in sorted(set(rec) | set(rep)):
        d = diffs.setdefault(name, SignalDiff(name))
        if name not in rec or name not in rep:
            d.missing += 1
            continue
        a, b = rec[name], rep[name]
        d.compared += 1
        if isinstance(a, str) or isinstance(b, str) or name.endswith(".gamma"):
            if a != b:
                d.mismatches += 1
                if d.worst_cycle is None:
                    d.worst_cycle = k
            continue
        delta = abs(float(a) - float(b))
        if not math.isfinite(delta):
            delta = math.inf
        if delta > d.max_abs:
            d.max_abs = delta
            d.worst_cycle = k


def last_running_cycle(cycles: list[RecordedCycle]) -> int | None:
    """Index of the last cycle whose recorded status frame says mode ``running`` (None: never running)."""
    last = None
    for k, cyc in enumerate(cycles):
        if cyc.commands.get("gateway.mode") == "running":
            last = k
    return last


def replay(
    cycles: list[RecordedCycle],
    gateway: Any,
    buses: ReplayBuses,
    codec: Any,
    lockstep: bool,
    period_s: float,
    progress: Any = None,
    perception: Any = None,
    cycle_s: list[float] | None = None,
    cycle_cpu_s: list[float] | None = None,
) -> dict[str, SignalDiff]:
    """Run ``gateway.cycle`` once per recorded cycle and compare its commands with the recorded ones.

    ``perception``: the ``ReplayPerception`` the gateway was built with (its recorded obstacle events are
    queued at their cycle), or None. ``cycle_s``: gets the wall time of each ``gateway.cycle`` call, s (the
    gateway's whole cycle: frames in, estimate, trigger, MPC, frames out, status); ``cycle_cpu_s``: the
    thread CPU time of each call, s (the same work without the time other processes took the CPU).
    """
    diffs: dict[str, SignalDiff] = {}
    t0 = cycles[0].t_s if cycles else 0.0
    for k, cyc in enumerate(cycles):
        if progress is not None:
            progress.update()
        buses.load(cyc.feedback)
        if perception is not None:
            perception.load(k)
        # the scheduler's clock: k * period (lockstep); realtime: the deadline grid the recorded SYNC
        # was sent on (a SYNC goes out right after its deadline; skipped periods advance the grid)
        t_s = k * period_s if lockstep else round((cyc.t_s - t0) / period_s) * period_s
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        gateway.cycle(CycleTick(k, t_s, 0.0))
        if cycle_s is not None:
            cycle_s.append(time.perf_counter() - t_start)
        if cycle_cpu_s is not None:
            cycle_cpu_s.append(time.thread_time() - cpu_start)
        replayed: dict[str, float | str] = {}
        for bus_name, msg in buses.sent:
            d = codec.decode(msg, bus_name)
            if d is not None:
                replayed.update(command_signals(d))
        _compare(cyc.commands, replayed, k, diffs)
    return diffs


def build_gateway(
    service_cfg: Any,
    can_cfg: Any,
    scenario: Any,
    controller_overrides: dict[str, Any],
    buses: ReplayBuses,
    clock: str = "lockstep",
    perception: Any = None,
) -> tuple[Any, Any, str]:
    """A Gateway as the service builds it (runner.open_service), on the replay bus.

    ``perception``: a ``ReplayPerception`` with the run's recorded obstacle events in place of the zenoh
    link (None: no zenoh, no obstacle events). Its perception clock: lockstep the cycle clock, as live;
    realtime the cycle clock plus the recorded offset of the perception clock (Unix time on the robot).
    """
    from hil_gateway.can.codec import Codec
    from hil_gateway.control.config import ControllerConfig
    from hil_gateway.control.controller import EventMpcController
    from hil_gateway.model.params import load_robot_params
    from hil_gateway.service.gateway import Gateway

    params = load_robot_params()
    ccfg = ControllerConfig.preset(scenario.controller, dt_s=can_cfg.control_period_s, **controller_overrides)
    controller = EventMpcController(ccfg, params, scenario)
    cfg = dataclasses.replace(
        service_cfg, clock=clock, scenario=scenario.name, perception_required="never", lockstep_wait_s=1e-3
    )
    codec = Codec(can_cfg)
    perception_clock = None
    if perception is not None and clock != "lockstep":
        offset = perception.clock_offset_s()
        perception_clock = lambda tick: tick.t_s + offset  # noqa: E731
    gw = Gateway(cfg, can_cfg, codec, buses, controller, scenario, params, perception, perception_clock, None)
    desc = ", ".join(
        f"{f.name}={getattr(ccfg, f.name)}"
        for f in dataclasses.fields(ccfg)
        if f.name in ("name", "np_steps", "nc_steps", "q_pos", "q_yaw", "r_u", "s_factor")
    )
    return gw, codec, desc


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``q_pos=2.0`` style ControllerConfig overrides (int, float, true/false, str). ValueError if bad."""
    from hil_gateway.control.config import ControllerConfig

    fields = {f.name: f for f in dataclasses.fields(ControllerConfig)}
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected NAME=VALUE, e.g. r_u=2.0")
        name, text = item.split("=", 1)
        if name not in fields:
            raise ValueError(
                f"--set {name}: no such controller option (options: {', '.join(sorted(fields))})"
            )
        value: Any
        if text.lower() in ("true", "false"):
            value = text.lower() == "true"
        else:
            try:
                value = int(text)
            except ValueError:
                try:
                    value = float(text)
                except ValueError:
                    value = text
        out[name] = value
    return out


def summarize(result: ReplayResult, tol: Tolerances) -> tuple[list[str], bool]:
    """Text lines of the report and whether the check failed."""
    lines = [f"replayed {result.cycles} cycles with controller {result.controller}"]
    failed = False
    for name in sorted(result.diffs):
        d = result.diffs[name]
        bad = exceeds(d, tol)
        failed |= bad
        if name.endswith((".torque_nm", ".position_m")):
            unit = "N m" if name.endswith("torque_nm") else "m"
            text = f"max |diff| {d.max_abs:.6g} {unit}"
        else:
            text = f"{d.mismatches} mismatching cycles"
        where = (
            f" (worst at cycle {d.worst_cycle})"
            if d.worst_cycle is not None and (d.max_abs or d.mismatches)
            else ""
        )
        missing = f", missing in {d.missing} cycles" if d.missing else ""
        lines.append(
            f"  {'FAIL' if bad else 'ok  '} {name:24s} {text}{where}{missing} over {d.compared} cycles"
        )
    lines.extend(f"  warning: {w}" for w in result.warnings)
    return lines, failed


def max_by_group(diffs: dict[str, SignalDiff]) -> dict[str, float]:
    """Largest numeric difference per signal family (torque_nm, position_m) and mismatch counts."""
    out: dict[str, float] = {}
    for d in diffs.values():
        key = d.name.split(".")[-1] if d.name.endswith(("torque_nm", "position_m")) else d.name
        val = d.max_abs if d.name.endswith(("torque_nm", "position_m")) else float(d.mismatches)
        out[key] = max(out.get(key, 0.0), val)
    return out
