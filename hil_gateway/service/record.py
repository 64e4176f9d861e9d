"""The record of one gateway cycle, handed to the gateway's hooks after the cycle (docs/service.md).

Whatever watches a running gateway (the demo's cycle and run logs, the obstacle-event log of
``hil_gateway.traces.obstacle_log``, replay-check's counts) reads these records instead of the gateway's
working state. A hook is any ``f(record)``; it runs in the control loop, so it must be quick and must not
raise (an exception propagates out of ``Gateway.cycle``). ``CycleState`` is the cycle's working memory
while the steps run (mutable, inside the gateway); ``CycleState.freeze`` makes the record of it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from hil_gateway.control.types import ControlCommand
from hil_gateway.estimation.estimator import StateEstimator
from hil_gateway.service.scheduler import CycleTick
from hil_gateway.service.supervisor import Mode
from hil_gateway.world.obstacles import ObstacleEvent


@dataclass(frozen=True)
class AcceptedObstacle:
    """An obstacle event the gateway accepted, with the perception clock it was validated against, s."""

    event: ObstacleEvent
    clock_s: float


def _nan(n: int) -> Callable[[], np.ndarray]:
    return lambda: np.full(n, np.nan)


@dataclass(frozen=True)
class CycleRecord:
    """What one cycle saw and decided (SI units; arrays are copies owned by the record).

    Attributes:
        cycle: gateway cycle index (0 = the gateway's first cycle).
        t_s: the cycle clock, s (``CycleTick.t_s``).
        mode: supervisor mode of the cycle.
        mission_t_s: mission (reference) time when the cycle began, s (0 before the mission started; it
            advances only while running).
        controller_t_s: mission time the controller stepped at in this cycle, s (None: no step).
        x: (10,) state estimate at ``t_s`` (nan before the first INS frame).
        torque_nm: (4,) torque decided this cycle, N m (a drive that is not enabled is sent 0).
        command: the controller's command of this cycle (None: no controller step).
        gamma, behaviour, solve_s, solver_ok, tracking_error: the command's fields (without a command:
            0, "hold", nan, True, (3,) nan).
        track_m, body_raise_m: track width and body raise the legs report (leg_fk), m (nan until known).
        frames: frames read in this cycle.
        feedback_to_command_s: wall time from the arrival of the last feedback frame used (the moment the
            wait for its burst of frames ended) to the commands being sent, s (None: no feedback this cycle).
        accepted_obstacles: obstacle events accepted since the previous record: the events this cycle's
            controller step saw first (events accepted before the first cycle are in cycle 0's record).
        obstacle_rejects: reasons of the obstacle messages rejected since the previous record.
        deadline_misses: the scheduler's deadline misses so far (``CycleTick.deadline_misses``).
        late_s: how late the cycle started after its deadline, s.
        cylinder_target_m: (4, 6) cylinder position set-points sent this cycle, m (leg i-1, cylinder
            j-1; nan until known).
        cylinder_position_m: (4, 6) cylinder positions the feedback reported, m (nan until reported).
        frame_errors: the codec's bad-frame counts so far, per reason (decode_error, bad_crc, ...).
        covariance: the estimator's covariance of ``x`` (``StateEstimator.covariance``; nan when unknown).
        perception_clock_s: the perception clock at this cycle (lockstep: the cycle clock; realtime: Unix
            time), s: the stamp of what the cycle publishes.
        status: the status message this cycle published (service.status; None: none was due).
    """

    cycle: int
    t_s: float
    mode: Mode
    mission_t_s: float = 0.0
    controller_t_s: float | None = None
    x: np.ndarray = field(default_factory=_nan(10))
    torque_nm: np.ndarray = field(default_factory=lambda: np.zeros(4))
    command: ControlCommand | None = None
    gamma: int = 0
    behaviour: str = "hold"
    solve_s: float = math.nan
    solver_ok: bool = True
    tracking_error: np.ndarray = field(default_factory=_nan(3))
    track_m: float = math.nan
    body_raise_m: float = math.nan
    frames: int = 0
    feedback_to_command_s: float | None = None
    accepted_obstacles: tuple[AcceptedObstacle, ...] = ()
    obstacle_rejects: tuple[str, ...] = ()
    deadline_misses: int = 0
    late_s: float = 0.0
    cylinder_target_m: np.ndarray = field(default_factory=lambda: np.full((4, 6), np.nan))
    cylinder_position_m: np.ndarray = field(default_factory=lambda: np.full((4, 6), np.nan))
    frame_errors: dict[str, int] = field(default_factory=dict)
    covariance: np.ndarray | None = None
    perception_clock_s: float = math.nan
    status: dict | None = None


CycleHook = Callable[[CycleRecord], None]


@dataclass
class CycleState:
    """What one cycle learned and decided so far (the working memory between the gateway's steps)."""

    tick: CycleTick
    frames: int = 0
    last_feedback_wall_s: float | None = None
    mission_t_s: float = 0.0
    controller_t_s: float | None = None
    command: ControlCommand | None = None
    torque_nm: np.ndarray = field(default_factory=lambda: np.zeros(4))
    feedback_to_command_s: float | None = None
    cylinder_target_m: np.ndarray | None = None
    cylinder_position_m: np.ndarray | None = None
    frame_errors: dict[str, int] = field(default_factory=dict)
    perception_clock_s: float = math.nan
    status: dict | None = None

    def note_outputs(
        self, cylinder_target_m: np.ndarray | None, cylinder_position_m: np.ndarray, frame_errors: dict
    ) -> None:
        """What the cycle sent and read, for the record, once its commands are out: cylinder set-points
        and positions (4, 6), m, and the bad-frame counts per reason (copied at ``freeze``); the wall time
        since the last feedback frame used (``feedback_to_command_s``)."""
        self.cylinder_target_m, self.cylinder_position_m = cylinder_target_m, cylinder_position_m
        self.frame_errors = frame_errors
        if self.last_feedback_wall_s is not None:
            self.feedback_to_command_s = time.perf_counter() - self.last_feedback_wall_s

    def freeze(
        self,
        cycle: int,
        mode: Mode,
        estimator: StateEstimator,
        accepted: Sequence[AcceptedObstacle],
        rejects: Sequence[str],
    ) -> CycleRecord:
        """The record of the finished cycle (the estimate is read at the cycle clock)."""
        cmd, poses, tick = self.command, estimator.poses, self.tick
        return CycleRecord(
            cycle=cycle,
            t_s=tick.t_s,
            mode=mode,
            mission_t_s=self.mission_t_s,
            controller_t_s=self.controller_t_s,
            x=estimator.state(tick.t_s) if estimator.has_ins else np.full(10, np.nan),
            torque_nm=self.torque_nm.copy(),
            command=cmd,
            gamma=int(cmd.gamma) if cmd is not None else 0,
            behaviour=cmd.behaviour if cmd is not None else "hold",
            solve_s=float(cmd.solve_s) if cmd is not None else math.nan,
            solver_ok=bool(cmd.solver_ok) if cmd is not None else True,
            tracking_error=(
                np.asarray(cmd.tracking_error, float).copy() if cmd is not None else np.full(3, np.nan)
            ),
            track_m=poses.track_m if poses is not None else math.nan,
            body_raise_m=poses.body_raise_m if poses is not None else math.nan,
            frames=self.frames,
            feedback_to_command_s=self.feedback_to_command_s,
            accepted_obstacles=tuple(accepted),
            obstacle_rejects=tuple(rejects),
            deadline_misses=tick.deadline_misses,
            late_s=tick.late_s,
            cylinder_target_m=_copy_46(self.cylinder_target_m),
            cylinder_position_m=_copy_46(self.cylinder_position_m),
            frame_errors={str(k): int(v) for k, v in self.frame_errors.items()},
            covariance=estimator.covariance,
            perception_clock_s=self.perception_clock_s,
            status=self.status,
        )


def _copy_46(a: np.ndarray | None) -> np.ndarray:
    """A (4, 6) float copy (nan when unknown)."""
    return np.full((4, 6), np.nan) if a is None else np.array(a, dtype=float).reshape(4, 6)
