"""Safe-stop supervisor: a pure state machine deciding whether the robot may move (docs/service.md).

Modes:
    starting   nodes are being enabled / feedback streams have not all arrived yet; zero torque.
    running    every node enabled, every stream fresh, perception healthy where needed: MPC in command.
    safe_stop  a cause appeared (stale stream, node fault, perception lost while a behaviour needs it,
               operator stop, start-up timeout, a CAN monitor cause (service.can_monitor: a second
               producer of a TPDO, a foreign NMT or master frame, EMCY where so configured), or, while
               running, a motion cause: tracking error, lag
               behind the reference, sustained slip, a diverging or infeasible plan, an implausible
               state estimate): zero torque or a controlled stop, cylinders held.
               Latched: it returns to running only when every cause is gone AND a resume was requested
               while in safe_stop, after the stop (a resume sent earlier, e.g. while running, is refused
               and counted: it can never un-latch a later stop), at most ``resume_window_s`` before the
               causes cleared.

Nothing here touches a clock or a bus: the caller passes ``now_s`` and the observations each cycle.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum


class Mode(StrEnum):
    """Operating mode of the gateway (also sent in the CAN status frame and the zenoh status)."""

    STARTING = "starting"
    RUNNING = "running"
    SAFE_STOP = "safe_stop"
    SHUTDOWN = "shutdown"


@dataclass(frozen=True)
class SupervisorConfig:
    """Timing of the safe-stop rules.

    Attributes:
        startup_timeout_s: if not every node is enabled with fresh streams within this time after start,
            the supervisor goes to safe_stop with cause ``startup_timeout``, s.
        resume_window_s: a resume request is honoured if the causes are gone at most this long after it, s.
        max_position_error_m: tracking error |(X, Y) - (X*, Y*)| above this while running: safe stop
            (cause ``tracking_error``), m. Default 0.5 m: ten times the paper's worst Test 1-2 error
            (0.095 m), far above INS noise (1 cm), well below a lane's width.
        max_yaw_error_deg: |psi - psi*| above this while running (cause ``tracking_error``), deg.
        max_lag_m: reference arc length ahead of the robot's by more than this (cause ``lag``), m.
        max_slip: largest |longitudinal slip| of the four wheels (eq 8) above this for ``slip_sustain_s``
            (cause ``slip``); 0.5 = 50 %, ten times the controller's 5 % bound: the wheels spin or lock.
        slip_sustain_s: how long the slip must stay above ``max_slip``, s.
        max_consecutive_fallbacks: this many control cycles in a row without a valid plan (solver
            failure, diverging plan, bad state) is cause ``plan``.
        max_position_std_m: the state estimate's position standard deviation above this (dead-reckoning
            too long, estimator unhealthy) is cause ``estimate``, m.
        events_kept: mode changes kept in ``events`` (a ring: the newest).
    """

    startup_timeout_s: float = 10.0
    resume_window_s: float = 2.0
    max_position_error_m: float = 0.5
    max_yaw_error_deg: float = 20.0
    max_lag_m: float = 3.0
    max_slip: float = 0.5
    slip_sustain_s: float = 0.5
    max_consecutive_fallbacks: int = 15
    max_position_std_m: float = 0.5
    events_kept: int = 1000

    def __post_init__(self) -> None:
        if not (self.startup_timeout_s > 0 and self.resume_window_s > 0):
            raise ValueError("supervisor: startup_timeout_s and resume_window_s must be > 0")
        for name in (
            "max_position_error_m",
            "max_yaw_error_deg",
            "max_lag_m",
            "max_slip",
            "slip_sustain_s",
            "max_position_std_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"supervisor: {name} must be a finite number > 0, got {v!r}")
        if self.max_consecutive_fallbacks < 1 or self.events_kept < 10:
            raise ValueError("supervisor: max_consecutive_fallbacks must be >= 1 and events_kept >= 10")


@dataclass(frozen=True)
class Observation:
    """What the supervisor looks at in one cycle.

    Attributes:
        now_s: the service clock, s.
        stream_age_s: feedback stream name -> time since its last valid frame, s (inf if never seen).
        stream_timeout_s: feedback stream name -> allowed age, s.
        all_enabled: every drive and cylinder reports OPERATION ENABLED.
        faulted_nodes: names of nodes in FAULT (or fault reaction active).
        perception_ok: perception's liveliness token is present and it is not sending garbage.
        perception_needed: the active behaviour depends on perception (widen, raise, ...).
        motion: how the robot moves under the MPC (None: not running or not known).
        bus_causes: the CAN monitor's safe-stop causes (``can:<kind>:<what>``, service.can_monitor).
    """

    now_s: float
    stream_age_s: Mapping[str, float]
    stream_timeout_s: Mapping[str, float]
    all_enabled: bool
    faulted_nodes: Sequence[str] = ()
    perception_ok: bool = True
    perception_needed: bool = False
    motion: MotionObservation | None = None
    bus_causes: Sequence[str] = ()


@dataclass(frozen=True)
class MotionObservation:
    """How the robot moves under the MPC (checked only while running; NaN = not known this cycle).

    Attributes:
        position_error_m: |(X, Y) - (X*, Y*)| of the estimate against the reference, m.
        yaw_error_rad: |psi - psi*|, rad.
        lag_m: reference arc length minus the robot's, m (positive: the robot is behind).
        max_abs_slip: largest |longitudinal slip| of the four wheels (eq 8), from the estimate.
        consecutive_fallbacks: control cycles in a row without a valid plan.
        position_std_m: the estimator's position standard deviation, m.
        estimate_ok: the estimator considers its state plausible (no long dropout, not diverged).
    """

    position_error_m: float = math.nan
    yaw_error_rad: float = math.nan
    lag_m: float = math.nan
    max_abs_slip: float = math.nan
    consecutive_fallbacks: int = 0
    position_std_m: float = math.nan
    estimate_ok: bool = True


def motion_causes(m: MotionObservation, cfg: SupervisorConfig, slip_sustained: bool) -> list[str]:
    """The motion causes of one running cycle (NaN figures are not judged)."""
    causes = []
    if m.position_error_m > cfg.max_position_error_m or abs(m.yaw_error_rad) > math.radians(
        cfg.max_yaw_error_deg
    ):
        causes.append("tracking_error")
    if m.lag_m > cfg.max_lag_m:
        causes.append("lag")
    if slip_sustained:
        causes.append("slip")
    if m.consecutive_fallbacks >= cfg.max_consecutive_fallbacks:
        causes.append("plan")
    if not m.estimate_ok or m.position_std_m > cfg.max_position_std_m:
        causes.append("estimate")
    return causes


def active_causes(obs: Observation) -> list[str]:
    """Every reason the robot must not move right now, e.g. ``stale:ins``, ``fault:drive1``."""
    causes = []
    for name, timeout in obs.stream_timeout_s.items():
        age = obs.stream_age_s.get(name, math.inf)
        if not age <= timeout:
            causes.append(f"stale:{name}")
    causes += [f"fault:{n}" for n in obs.faulted_nodes]
    if obs.perception_needed and not obs.perception_ok:
        causes.append("perception_lost")
    causes += list(obs.bus_causes)
    return causes


@dataclass
class Supervisor:
    """The latched safe-stop state machine (module docstring). Call ``update`` once per cycle."""

    config: SupervisorConfig = field(default_factory=SupervisorConfig)
    mode: Mode = Mode.STARTING
    start_s: float | None = None
    stop_reasons: list[str] = field(default_factory=list)  # why the latest safe stop happened
    causes: list[str] = field(default_factory=list)  # causes active in the latest cycle
    safe_stops: int = 0
    resumes: int = 0
    resumes_refused: int = 0
    stopped_at_s: float | None = None  # when the latest safe stop began, s
    events: deque[tuple[float, str, str]] = field(
        default_factory=lambda: deque(maxlen=1000)
    )  # (t_s, mode, why)
    _resume_at_s: float | None = None
    _operator_stop: bool = False
    _slip_since_s: float | None = None

    def __post_init__(self) -> None:
        self.events = deque(self.events, maxlen=self.config.events_kept)

    def request_resume(self, now_s: float) -> bool:
        """The documented resume command arrived (zenoh put on bitnaza/gateway/command, or SIGUSR1).

        Accepted (True) only in safe_stop and only when newer than the stop; otherwise refused and
        counted (``resumes_refused``), so a stale resume can never clear a later stop.
        """
        if self.mode is not Mode.SAFE_STOP or self.stopped_at_s is None or now_s < self.stopped_at_s:
            self.resumes_refused += 1
            self.events.append((now_s, self.mode.value, "resume refused: not in safe_stop"))
            return False
        self._resume_at_s = now_s
        self._operator_stop = False
        return True

    def request_stop(self) -> None:
        """Operator stop: latch safe_stop until a resume request."""
        self._operator_stop = True

    @property
    def resume_pending(self) -> bool:
        """A resume request is waiting for the causes to clear (the master resets faults meanwhile)."""
        return self._resume_at_s is not None

    @property
    def may_move(self) -> bool:
        """True only in running: the MPC's torques may reach the drives."""
        return self.mode is Mode.RUNNING

    def _to(self, mode: Mode, now_s: float, why: str) -> None:
        self.mode = mode
        self.events.append((now_s, mode.value, why))

    def update(self, obs: Observation) -> Mode:
        """Advance the state machine by one cycle and return the new mode."""
        now = obs.now_s
        if self.start_s is None:
            self.start_s = now
        causes = active_causes(obs)
        if not obs.all_enabled:
            causes.append("not_enabled")
        if self._operator_stop:
            causes.append("operator_stop")
        m = obs.motion
        if self.mode is Mode.RUNNING and m is not None:
            if m.max_abs_slip > self.config.max_slip:
                self._slip_since_s = now if self._slip_since_s is None else self._slip_since_s
            else:
                self._slip_since_s = None
            sustained = (
                self._slip_since_s is not None and now - self._slip_since_s >= self.config.slip_sustain_s
            )
            causes += motion_causes(m, self.config, sustained)
        else:
            self._slip_since_s = None
        self.causes = causes
        if self._resume_at_s is not None and now - self._resume_at_s > self.config.resume_window_s:
            self._resume_at_s = None
            self.resumes_refused += 1
            self.events.append((now, self.mode.value, "resume refused: " + ",".join(causes)))
        if self.mode is Mode.STARTING:
            if not causes:
                self._to(Mode.RUNNING, now, "start-up complete")
                self._resume_at_s = None
            elif now - self.start_s > self.config.startup_timeout_s:
                self._stop(now, ["startup_timeout", *causes])
        elif self.mode is Mode.RUNNING:
            if causes:
                self._stop(now, causes)
        elif self.mode is Mode.SAFE_STOP:
            if self._resume_at_s is not None and not causes:
                self._resume_at_s = None
                self.resumes += 1
                self._to(Mode.RUNNING, now, "resumed")
        return self.mode

    def _stop(self, now_s: float, reasons: list[str]) -> None:
        self.stop_reasons = reasons
        self.safe_stops += 1
        self.stopped_at_s = now_s
        self._resume_at_s = None  # nothing requested before this stop may clear it
        self._to(Mode.SAFE_STOP, now_s, ",".join(reasons))

    def shutdown(self, now_s: float) -> None:
        """Enter shutdown (terminal): the caller ramps torque to zero and disables the drives."""
        if self.mode is not Mode.SHUTDOWN:
            self._to(Mode.SHUTDOWN, now_s, "shutdown requested")
