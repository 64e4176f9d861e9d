"""The gateway's control cycle: state in, frames out (docs/service.md).

One ``cycle`` per control period, each step a separate method:

1. ``send_sync``      NMT start while a node is not operational, then one SYNC per physical bus
                      (service.commands).
2. ``collect``        read the frames that answer the SYNC (lockstep: until every fresh stream answered).
3. ``apply_frame``    decoded frames -> CiA 402 master, estimator, stream ages (service.feedback).
4. ``poll_zenoh``     obstacle events, perception liveliness, resume/stop commands (service.intake).
5. ``supervise``      safe-stop rules -> mode (service.supervisor, observation from service.feedback).
6. ``decide``         running: EventMpcController.step at the mission time; otherwise a controlled stop
                      (service.mission).
7. ``send_commands``  torque RPDOs (controlword from the master), cylinder RPDOs (leg_ik of the planned
                      track, body raise and steering), the CAN status frame (service.commands).
8. ``publish_status`` JSON on bitnaza/gateway/status every status period (service.status).

Then the cycle's ``CycleRecord`` (service.record) goes to every hook (the ROS 2 view, service.ros2, is
one: ``runner.open_service`` adds it). Nothing here blocks on zenoh; zenoh's threads only fill inboxes
(perception.obstacles.Inbox).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import can
import numpy as np

from hil_gateway.can.buses import BusSet
from hil_gateway.control.types import ControlCommand
from hil_gateway.model.stewart import leg_geometries
from hil_gateway.perception.obstacles import ObstacleTable
from hil_gateway.perception.zenoh_link import GatewayZenoh
from hil_gateway.service.cia402_master import Cia402Master
from hil_gateway.service.commands import CommandSender, status_frame_fields
from hil_gateway.service.config import ServiceConfig
from hil_gateway.service.feedback import Feedback, make_estimator
from hil_gateway.service.intake import ZenohIntake, default_perception_clock, perception_needed
from hil_gateway.service.mission import Controller, MissionClock, ShutdownRamp, stop_torque
from hil_gateway.service.record import CycleHook, CycleRecord, CycleState
from hil_gateway.service.scheduler import CycleTick
from hil_gateway.service.status import gateway_status, status_mode
from hil_gateway.service.supervisor import Mode, Supervisor


class Gateway:
    """The service core. Build it, then call ``cycle(tick)`` once per period (``runner.run_loop`` does).

    Args:
        cfg: service configuration.
        can_cfg: the [can] configuration (bus names, node ids, control period).
        codec: hil_gateway.can.codec.Codec.
        buses: the open buses (BusSet).
        controller: EventMpcController (or anything with the same ``step``).
        scenario: gives the reference path (mission-time alignment, arc length) and the local-frame origin.
        params: RobotParams (nominal track, leg geometry).
        zenoh_link: the zenoh endpoints, or None to run without zenoh (no perception then).
        perception_clock: clock of the obstacle events' stamps (lockstep: the cycle clock; realtime:
            time.time), s.
        pump: called after each send (embedded demo: lets the in-process emulator handle the frames).
        hooks: called with each cycle's CycleRecord (more with ``add_hook``).
    """

    def __init__(
        self,
        cfg: ServiceConfig,
        can_cfg: Any,
        codec: Any,
        buses: BusSet,
        controller: Controller,
        scenario: Any,
        params: Any,
        zenoh_link: GatewayZenoh | None = None,
        perception_clock: Callable[[CycleTick], float] | None = None,
        pump: Callable[[], None] | None = None,
        hooks: Iterable[CycleHook] = (),
    ) -> None:
        self.cfg, self.can_cfg, self.codec, self.buses = cfg, can_cfg, codec, buses
        self.controller, self.scenario, self.zenoh = controller, scenario, zenoh_link
        self.pump = pump or (lambda: None)
        self.period_s = float(can_cfg.control_period_s)
        self.lockstep = cfg.clock == "lockstep"
        self.perception_clock = perception_clock or default_perception_clock(self.lockstep)
        d0 = float(params.track_nominal_m)
        self.wheel_radius_m = float(params.wheel_radius_m)
        self.estimator = make_estimator(scenario, d0, cfg.estimator, cfg.ins_position_std_m)
        self.master = Cia402Master.for_robot(codec)
        self.supervisor = Supervisor(cfg.supervisor)
        self.obstacles = ObstacleTable(cfg.perception)
        self.intake = ZenohIntake(self.obstacles, zenoh_link, self.perception_clock)
        geoms = leg_geometries(params)
        ins_every_cycle = can_cfg.ins.inspvacmp_rate_hz * self.period_s >= 0.999
        self.feedback = Feedback.for_service(codec, self.master, self.estimator, geoms, cfg, ins_every_cycle)
        self.commands = CommandSender(codec, can_cfg, self.master, buses, geoms, d0)
        self.mission = MissionClock(self.period_s, controller, scenario.path)
        self.ramp = ShutdownRamp(cfg.shutdown_brake_max_s)
        self.shutdown_requested = False  # set by SIGINT/SIGTERM handlers (or a caller)
        self.resume_requested = False  # set by the SIGUSR1 handler; applied at the next cycle
        self.last_command: ControlCommand | None = None
        self.now_s = 0.0  # the cycle clock of the current (latest) cycle, s
        self.cycles = 0  # cycles run
        self.last_tick = CycleTick(0, 0.0, 0.0)
        self._last_status_s = -math.inf
        self._hooks: list[CycleHook] = list(hooks)
        self.last_record: CycleRecord | None = None  # the latest cycle's record

    def add_hook(self, hook: CycleHook) -> None:
        """Call ``hook(record)`` after every cycle (after the hooks given before)."""
        self._hooks.append(hook)

    # ---- 1. SYNC ----------------------------------------------------------------------------------
    def send_sync(self, now_s: float) -> None:
        """NMT 'start' while nodes are not operational, then SYNC on each bus (CommandSender.send_sync)."""
        if self.lockstep:  # late answers to the previous SYNC first (Feedback.apply_pending)
            self.feedback.apply_pending(self.buses, self.now_s)
        self.commands.send_sync(now_s)
        self.pump()

    # ---- 2. + 3. feedback -------------------------------------------------------------------------
    def collect(self, state: CycleState) -> None:
        """Read the frames answering the SYNC (service.feedback.Feedback.collect; wait limit: lockstep
        ``lockstep_wait_s``, realtime half a period)."""
        wait_s = self.cfg.lockstep_wait_s if self.lockstep else 0.5 * self.period_s
        coalesce_s = 0.0 if self.lockstep else self.cfg.feedback_coalesce_s
        self.feedback.collect(self.buses, state, self.now_s, self.lockstep, wait_s, coalesce_s)

    def apply_frame(self, bus_name: str, msg: can.Message) -> bool:
        """Decode one frame and feed it to the master / estimator; True if it was feedback we use."""
        return self.feedback.apply(bus_name, msg, self.now_s)

    # ---- 4. zenoh ---------------------------------------------------------------------------------
    def poll_zenoh(self, tick: CycleTick, clock_s: float | None = None) -> None:
        """Hand over what zenoh's threads received: obstacles, liveliness changes, commands (obstacle stamps
        judged at ``clock_s``, the cycle's perception clock; None: read it now)."""
        if self.resume_requested:
            self.resume_requested = False
            self.apply_command("resume", "signal:SIGUSR1")
        for cmd, sender in self.intake.poll(tick, clock_s):
            self.apply_command(cmd, sender)

    def apply_command(self, cmd: str, sender: str = "local") -> None:
        """'resume' (also SIGUSR1) or 'stop' ("bad": a message that was none), logged with its sender and
        outcome (intake.CommandLog)."""
        self.intake.apply_command(cmd, sender, self.now_s, self.supervisor, self.master)

    # ---- 5. safe-stop rules -----------------------------------------------------------------------
    def supervise(self) -> Mode:
        """The safe-stop rules (service.supervisor) on this cycle's observations -> mode."""
        now = self.now_s
        needed = perception_needed(self.cfg.perception_required, self.last_command, self.supervisor.mode)
        running = self.supervisor.mode is Mode.RUNNING
        motion = self.mission.motion(running, self.last_command, self.estimator, now, self.wheel_radius_m)
        obs = self.feedback.observation(now, self.obstacles.perception_ok, needed, motion)
        if self.shutdown_requested:
            self.supervisor.shutdown(now)
            return Mode.SHUTDOWN
        if self.supervisor.resume_pending and self.master.faulted:
            self.master.request_fault_reset()
        return self.supervisor.update(obs)

    # ---- 6. decide --------------------------------------------------------------------------------
    def decide(self, state: CycleState, mode: Mode) -> None:
        """Running: a controller step at the mission time; shutdown: the ramp; otherwise stop torques."""
        now, fb = self.now_s, self.feedback
        state.mission_t_s = self.mission.t_s
        if mode is Mode.RUNNING and self.estimator.has_ins:
            visible = self.obstacles.visible(state.perception_clock_s)
            t, cmd = self.mission.controller_step(self.estimator, now, visible, self.supervisor.resumes)
            self.last_command = state.command = cmd
            state.controller_t_s = t
            state.torque_nm = np.asarray(cmd.motor_torque_nm, dtype=float).copy()
            self.commands.plan(cmd, fb.cyl_pos_m)
        else:  # safe stop: brake; shutdown: the ramp; otherwise zero (service.mission.stop_torque)
            usable, r_m = fb.drives_usable(now, self.master.faulted), self.wheel_radius_m
            state.torque_nm, disable = stop_torque(
                mode, now, self.estimator, usable, self.cfg, self.ramp, r_m
            )
            if disable:
                self.master.want_enabled = False
        self.commands.hold_if_unplanned(fb.cyl_pos_m)
        self.estimator.on_torque(state.torque_nm, now)

    # ---- 7. commands ------------------------------------------------------------------------------
    def send_commands(self, state: CycleState, mode: Mode) -> None:
        running = mode is Mode.RUNNING
        fields = status_frame_fields(state.command, self.last_command, running)
        mode_name = status_mode(mode, self.master.all_enabled, self.supervisor.stop_reasons)
        self.commands.send(state.torque_nm, mode_name, fields)
        self.pump()
        state.note_outputs(self.commands.cyl_target_m, self.feedback.cyl_pos_m, self.codec.errors)

    # ---- 8. status --------------------------------------------------------------------------------
    def status(self) -> dict:
        """The status message (JSON on bitnaza/gateway/status; docs/service.md)."""
        return gateway_status(self)

    def publish_status(self, state: CycleState) -> None:
        """The status message every status period (kept in the cycle's record)."""
        if self.zenoh is None or self.now_s - self._last_status_s < self.cfg.status_period_s - 1e-9:
            return
        self._last_status_s = self.now_s
        state.status = self.status()
        self.zenoh.publish_status(state.status)

    # ---- the whole cycle --------------------------------------------------------------------------
    def cycle(self, tick: CycleTick) -> Mode:
        """One control period: steps 1-8, then the record to the hooks."""
        self.now_s, self.last_tick = tick.t_s, tick
        self.cycles += 1
        state = CycleState(tick)
        self.feedback.start_period(tick.t_s)
        self.send_sync(tick.t_s)
        self.collect(state)
        self.feedback.update_leg_poses()
        # read once a cycle (realtime: Unix time, a system call in User-Mode Linux)
        state.perception_clock_s = self.perception_clock(tick)
        self.poll_zenoh(tick, state.perception_clock_s)
        mode = self.supervise()
        self.decide(state, mode)
        self.send_commands(state, mode)
        self.publish_status(state)
        rec = state.freeze(self.cycles - 1, mode, self.estimator, *self.intake.take_obstacle_news())
        self.last_record = rec
        for hook in self._hooks:
            hook(rec)
        return mode

    # ---- what the runner and the reports read -----------------------------------------------------
    @property
    def mode(self) -> Mode:
        """The supervisor's mode."""
        return self.supervisor.mode

    @property
    def mission_t_s(self) -> float:
        """The mission (reference) time the next controller step will use, s."""
        return self.mission.t_s

    @property
    def shutdown_done(self) -> bool:
        """Shutdown finished: drives disabled, or 1 s past the ramp without every node confirming."""
        return self.ramp.done(self.now_s, self.disabled)

    @property
    def disabled(self) -> bool:
        """After shutdown: every node left OPERATION ENABLED."""
        return not self.master.want_enabled and self.master.all_disabled
