"""The gateway's control cycle: state in, frames out (docs/service.md).

One ``cycle`` per control period, each step a separate method:

1. ``send_sync``      NMT start while a node is not operational, then one SYNC per physical bus.
2. ``collect``        read the frames that answer the SYNC (lockstep: until every fresh stream answered).
3. ``apply_frame``    decoded frames -> CiA 402 master, estimator, stream ages.
4. ``poll_zenoh``     obstacle events, perception liveliness, resume/stop commands.
5. ``supervise``      safe-stop rules -> mode.
6. ``decide``         running: EventMpcController.step at the mission time; otherwise a controlled stop.
7. ``send_commands``  torque RPDOs (controlword from the master), cylinder RPDOs (leg_ik of the planned
                      track, body raise and steering), the CAN status frame.
8. ``publish_status`` JSON on bitnaza/gateway/status every status period.

Nothing here blocks on zenoh; zenoh's threads only fill inboxes (service.obstacles.Inbox).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
import numpy as np

from hil_gateway.control.types import ControlCommand
from hil_gateway.estimation.estimator import InsSample, StateEstimator
from hil_gateway.model.stewart import LegPose, clip_to_stroke, leg_fk, leg_geometries, leg_ik
from hil_gateway.perception.obstacles import ObstacleTable
from hil_gateway.perception.zenoh_link import GatewayZenoh, parse_command
from hil_gateway.service.cia402_master import Cia402Master
from hil_gateway.service.config import ServiceConfig
from hil_gateway.service.scheduler import CycleTick
from hil_gateway.service.supervisor import Mode, Observation, Supervisor
from hil_gateway.world.geodesy import EnuOrigin, geodetic_to_enu
from hil_gateway.world.obstacles import ObstacleEvent

# gateway status frame enumerations (docs/can-interface.md, GATEWAY_STATUS)
# controller behaviour name -> GATEWAY_STATUS Behaviour (the frame has fewer names; unknown -> "other")
STATUS_BEHAVIOUR = {
    "track": "track",
    "widen": "widen",
    "wide": "widen",
    "restore": "restore",
    "raise": "raise",
    "raised": "raise",
    "lower": "restore",
    "bypass": "bypass",
    "stop": "hold",
    "hold": "hold",
}
QUIET_S = 0.05  # lockstep start-up: the plant has answered when the bus is quiet this long, s


class BusIO(Protocol):
    """What the gateway needs from the buses (hil_gateway.can.buses.CanBuses provides it)."""

    def send(self, bus_name: str, msg: can.Message | list[can.Message]) -> int: ...

    def recv(self, timeout_s: float = 0.0) -> tuple[str, can.Message] | None: ...


class Controller(Protocol):
    def step(self, t_s: float, x: np.ndarray, obstacles: Sequence[ObstacleEvent] = ()) -> ControlCommand: ...


@dataclass
class CycleLog:
    """Per-cycle record kept for the demo's report (SI units)."""

    t_s: list[float] = field(default_factory=list)
    mission_t_s: list[float] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    u_nm: list[np.ndarray] = field(default_factory=list)
    gamma: list[int] = field(default_factory=list)
    behaviour: list[str] = field(default_factory=list)
    solve_s: list[float] = field(default_factory=list)
    solver_ok: list[bool] = field(default_factory=list)
    tracking_error: list[np.ndarray] = field(default_factory=list)
    track_m: list[float] = field(default_factory=list)
    body_raise_m: list[float] = field(default_factory=list)
    feedback_to_command_s: list[float] = field(default_factory=list)


@dataclass
class CycleState:
    """What one cycle learned and decided (the service's working memory between the steps)."""

    tick: CycleTick
    frames: int = 0
    last_feedback_wall_s: float | None = None
    command: ControlCommand | None = None
    torque_nm: np.ndarray = field(default_factory=lambda: np.zeros(4))


def _stream_names(n_legs: int = 4, n_cyl: int = 6) -> list[str]:
    names = [f"drive{i}.{k}" for i in range(1, 5) for k in ("status", "motion")]
    names += [f"leg{leg}.cyl{c}" for leg in range(1, n_legs + 1) for c in range(1, n_cyl + 1)]
    return [*names, "ins"]


class Gateway:
    """The service core. Build it, then call ``cycle(tick)`` once per period (``run_loop`` does that).

    Args:
        cfg: service configuration.
        can_cfg: the [can] configuration (bus names, node ids, control period).
        codec: hil_gateway.can.codec.Codec.
        buses: the open buses (BusIO).
        controller: EventMpcController (or anything with the same ``step``).
        scenario: gives the reference (for tracking errors while stopped) and the local-frame origin.
        params: RobotParams (nominal track, leg geometry).
        zenoh_link: the zenoh endpoints, or None to run without zenoh (no perception then).
        perception_clock: clock of the obstacle events' stamps (lockstep: the cycle clock; realtime:
            time.time), s.
        pump: called after each send (embedded demo: lets the in-process emulator handle the frames).
    """

    def __init__(
        self,
        cfg: ServiceConfig,
        can_cfg: Any,
        codec: Any,
        buses: BusIO,
        controller: Controller,
        scenario: Any,
        params: Any,
        zenoh_link: GatewayZenoh | None = None,
        perception_clock: Callable[[CycleTick], float] | None = None,
        pump: Callable[[], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.can_cfg = can_cfg
        self.codec = codec
        self.buses = buses
        self.controller = controller
        self.scenario = scenario
        self.params = params
        self.zenoh = zenoh_link
        self.pump = pump or (lambda: None)
        self.period_s = float(can_cfg.control_period_s)
        self.lockstep = cfg.clock == "lockstep"
        if perception_clock is None:
            perception_clock = (lambda tick: tick.t_s) if self.lockstep else (lambda tick: time.time())
        self.perception_clock = perception_clock
        self.geoms = leg_geometries(params)
        self.d0 = float(params.track_nominal_m)
        origin = EnuOrigin(*scenario.origin)
        self.estimator = StateEstimator(
            lambda lat, lon, h: geodetic_to_enu(lat, lon, h, origin)[:2], nominal_track_m=self.d0
        )
        self.estimator.set_initial_yaw(float(scenario.initial_state[2]))
        nodes = [(f"drive{w}", codec.drive_node(w)) for w in range(1, 5)]
        nodes += [
            (f"leg{leg}.cyl{c}", codec.cylinder_node(leg, c)) for leg in range(1, 5) for c in range(1, 7)
        ]
        self.master = Cia402Master.for_nodes(nodes)
        self.supervisor = Supervisor(cfg.supervisor)
        self.obstacles = ObstacleTable(cfg.perception)
        self.streams = _stream_names()
        t = cfg.timeouts
        self.stream_timeout_s = {
            s: (t.ins_s if s == "ins" else t.drive_s if s.startswith("drive") else t.cylinder_s)
            for s in self.streams
        }
        self.last_rx_s: dict[str, float] = {}
        self.rx_this_cycle: set[str] = set()
        self.expected: set[str] = set()
        self.ins_every_cycle = can_cfg.ins.inspvacmp_rate_hz * self.period_s >= 0.999
        self.cyl_pos_m = np.full((4, 6), np.nan)
        self.cyl_target_m: np.ndarray | None = None
        self.leg_poses: list[LegPose | None] = [None] * 4
        self.mission_t_s = 0.0  # the controller's (reference) time: advances only while running
        self.mission_started = False
        self.perception_now_s = 0.0  # the obstacle events' clock at the latest poll, s
        self.last_command: ControlCommand | None = None
        self.last_torque_nm = np.zeros(4)
        self.now_s = 0.0
        self.cycles = 0
        self.emcy: list[tuple[float, str, int]] = []
        self.command_errors: Counter = Counter()
        self.shutdown_requested = False  # set by SIGINT/SIGTERM handlers (or a caller)
        self.resume_requested = False  # set by the SIGUSR1 handler; applied at the next cycle
        self._shutdown_start_s: float | None = None
        self._shutdown_from_nm = np.zeros(4)
        self._last_status_s = -math.inf
        self.log = CycleLog()

    # ---- 1. SYNC ----------------------------------------------------------------------------------
    def send_sync(self, now_s: float) -> None:
        """NMT 'start' (broadcast, rate-limited) while nodes are not operational, then SYNC on each bus."""
        buses = self.can_cfg.sync_buses()
        if self.lockstep:
            # late answers to the previous SYNC: apply them now, so they are never taken for answers to
            # this one (that would leave the gateway one period behind the plant)
            while (item := self.buses.recv(timeout_s=0.0)) is not None:
                self.apply_frame(*item)
        if self.master.nmt_start_due(now_s):
            for b in buses:
                self.buses.send(b, self.codec.encode_nmt("start", 0))
        for b in buses:
            self.buses.send(b, self.codec.encode_sync())
        self.pump()

    # ---- 2. + 3. feedback -------------------------------------------------------------------------
    def collect(self, state: CycleState) -> None:
        """Read frames until every expected stream answered this SYNC or the wait limit passed.

        Expected: the streams that answered the previous SYNC (INS only in lockstep at the control rate).
        Lockstep start-up (nothing expected yet): read until the bus has been quiet for QUIET_S.
        """
        self.rx_this_cycle = set()
        limit = self.cfg.lockstep_wait_s if self.lockstep else 0.5 * self.period_s
        end = time.perf_counter() + limit
        while True:
            remaining = end - time.perf_counter()
            need = self.expected - self.rx_this_cycle
            if need and remaining > 0:
                timeout = remaining
            elif self.lockstep and not self.expected and remaining > 0:
                timeout = min(remaining, QUIET_S)
            else:
                timeout = 0.0
            item = self.buses.recv(timeout_s=timeout)
            if item is None:
                if need and time.perf_counter() < end:
                    continue
                break
            bus_name, msg = item
            state.frames += 1
            if self.apply_frame(bus_name, msg):
                state.last_feedback_wall_s = time.perf_counter()
        self.expected = {
            s for s in self.rx_this_cycle if s != "ins" or (self.ins_every_cycle and self.lockstep)
        }

    def apply_frame(self, bus_name: str, msg: can.Message) -> bool:
        """Decode one frame and feed it to the master / estimator; True if it was feedback we use."""
        dec = self.codec.decode(msg, bus_name)
        if dec is None:
            return False
        now = self.now_s
        kind, dev, sig = dec.kind, dec.device, dec.signals
        stream: str | None = None
        if kind == "drive_status":
            self.master.on_statusword(dev, int(sig["statusword"]))
            stream = f"{dev}.status"
        elif kind == "drive_motion":
            self.estimator.on_wheel_speed(dec.index[0] - 1, float(sig["wheel_speed_radps"]))
            stream = f"{dev}.motion"
        elif kind == "cylinder_status":
            self.master.on_statusword(dev, int(sig["statusword"]))
            leg, cyl = dec.index
            self.cyl_pos_m[leg - 1, cyl - 1] = float(sig["position_m"])
            stream = dev
        elif kind == "ins_pva":
            self.estimator.on_ins(
                InsSample(
                    t_s=now,
                    lat_deg=float(sig["latitude_deg"]),
                    lon_deg=float(sig["longitude_deg"]),
                    height_m=float(sig["height_m"]),
                    vel_north_mps=float(sig["vel_north_mps"]),
                    vel_east_mps=float(sig["vel_east_mps"]),
                    azimuth_rad=float(sig["azimuth_rad"]),
                    azimuth_rate_radps=float(sig["azimuth_rate_radps"]),
                )
            )
            stream = "ins"
        elif kind == "heartbeat":
            if dev in self.master.nodes:
                self.master.on_heartbeat(dev, int(sig["state"]))
        elif kind == "emcy":
            self.emcy.append((now, dev, int(sig["error_code"])))
        if stream is None:
            return False
        self.last_rx_s[stream] = now
        self.rx_this_cycle.add(stream)
        return True

    def update_leg_poses(self) -> None:
        """Forward kinematics of each leg whose six cylinder positions are known."""
        for i, geom in enumerate(self.geoms):
            pos = self.cyl_pos_m[i]
            if np.all(np.isfinite(pos)):
                try:
                    self.leg_poses[i] = leg_fk(pos, geom, guess=self.leg_poses[i])
                except Exception:  # noqa: BLE001 - FK not converging must not stop the loop
                    self.command_errors["leg_fk"] += 1
        if all(p is not None for p in self.leg_poses):
            ps = [p for p in self.leg_poses if p is not None]
            self.estimator.on_leg_poses(
                [p.lateral_m for p in ps], [p.height_m for p in ps], [p.yaw_rad for p in ps]
            )

    # ---- 4. zenoh ---------------------------------------------------------------------------------
    def poll_zenoh(self, tick: CycleTick) -> None:
        """Hand over what zenoh's threads received: obstacles, liveliness changes, commands."""
        if self.resume_requested:
            self.resume_requested = False
            self.apply_command("resume")
        z = self.zenoh
        if z is None:
            return
        for key, alive in z.liveliness.drain():
            self.obstacles.liveliness(key, alive)
        self.perception_now_s = self.perception_clock(tick)
        self.obstacles.ingest(z.obstacles.drain(), self.perception_now_s)
        for payload in z.commands.drain():
            try:
                cmd = parse_command(payload)
            except ValueError:
                self.command_errors["bad_command"] += 1
                continue
            self.apply_command(cmd)

    def apply_command(self, cmd: str) -> None:
        """'resume' (also SIGUSR1) or 'stop'."""
        if cmd == "resume":
            self.supervisor.request_resume(self.now_s)
            self.master.request_fault_reset()
        elif cmd == "stop":
            self.supervisor.request_stop()

    # ---- 5. safe-stop rules -----------------------------------------------------------------------
    def perception_needed(self) -> bool:
        req = self.cfg.perception_required
        if req == "always":
            return True
        if req == "never":
            return False
        cmd = self.last_command
        return cmd is not None and cmd.behaviour not in ("track", "") and self.supervisor.mode is Mode.RUNNING

    def supervise(self) -> Mode:
        now = self.now_s
        ages = {s: now - t for s, t in self.last_rx_s.items()}
        obs = Observation(
            now_s=now,
            stream_age_s=ages,
            stream_timeout_s=self.stream_timeout_s,
            all_enabled=self.master.all_enabled,
            faulted_nodes=self.master.faulted,
            perception_ok=self.obstacles.perception_ok,
            perception_needed=self.perception_needed(),
        )
        if self.shutdown_requested:
            self.supervisor.shutdown(now)
            return Mode.SHUTDOWN
        if self.supervisor.resume_pending and self.master.faulted:
            self.master.request_fault_reset()
        return self.supervisor.update(obs)

    # ---- 6. decide --------------------------------------------------------------------------------
    def stop_torque(self) -> np.ndarray:
        """Controlled stop: u_i = -k w_i (bounded) on every drive whose feedback is fresh, else zero.

        Drives that are faulted or silent get zero (they would not apply it anyway); the others keep
        braking so the robot stops even when one drive is lost.
        """
        u = np.zeros(4)
        k, lim = self.cfg.brake_gain_nm_per_radps, self.cfg.brake_torque_max_nm
        if k == 0.0:
            return u
        timeout = self.stream_timeout_s["drive1.motion"]
        faulted = set(self.master.faulted)
        w = self.estimator.wheel_speed_radps
        for i in range(4):
            dev = f"drive{i + 1}"
            fresh = self.now_s - self.last_rx_s.get(f"{dev}.motion", -math.inf) <= timeout
            if fresh and dev not in faulted:
                u[i] = float(np.clip(-k * w[i], -lim, lim))
        return u

    def decide(self, state: CycleState, mode: Mode) -> None:
        if mode is Mode.RUNNING and self.estimator.has_ins:
            x = self.estimator.state(self.now_s)
            if not self.mission_started:
                self.mission_t_s = self.align_mission_time(x)
                self.mission_started = True
            visible = self.obstacles.visible(self.perception_clock(state.tick))
            cmd = self.controller.step(self.mission_t_s, x, visible)
            self.last_command = cmd
            state.command = cmd
            state.torque_nm = np.asarray(cmd.motor_torque_nm, dtype=float).copy()
            self.cyl_target_m = self.cylinder_targets(cmd)
            self.mission_t_s += self.period_s
        elif mode is Mode.SHUTDOWN:
            if self._shutdown_start_s is None:
                self._shutdown_start_s = self.now_s
                self._shutdown_from_nm = self.last_torque_nm.copy()
            frac = max(0.0, 1.0 - (self.now_s - self._shutdown_start_s) / self.cfg.shutdown_ramp_s)
            state.torque_nm = self._shutdown_from_nm * frac
            if frac == 0.0:
                self.master.want_enabled = False
        else:
            state.torque_nm = self.stop_torque() if mode is Mode.SAFE_STOP else np.zeros(4)
        if self.cyl_target_m is None and np.all(np.isfinite(self.cyl_pos_m)):
            self.cyl_target_m = self.cyl_pos_m.copy()  # hold where the legs are until the MPC plans
        self.last_torque_nm = state.torque_nm

    def align_mission_time(self, x: np.ndarray) -> float:
        """Mission time at which the reference reaches the robot's arc length (start-up coasting), s.

        The plant may roll during start-up (nodes being enabled); starting the reference at t = 0 would
        leave the robot ahead of it. 0 when the controller has no time law (``time_of_s``).
        """
        time_of_s = getattr(self.controller, "time_of_s", None)
        if time_of_s is None:
            return 0.0
        s_m, _ = self.scenario.path.project(float(x[0]), float(x[1]))
        t0 = float(time_of_s(max(0.0, float(s_m))))
        return t0 if math.isfinite(t0) and t0 >= 0.0 else 0.0

    def cylinder_targets(self, cmd: ControlCommand) -> np.ndarray:
        """(4, 6) cylinder elongations, m: leg_ik of lateral (d - d0)/2, body raise, steering delta_i."""
        lateral = 0.5 * (float(cmd.track_m) - self.d0)
        out = np.empty((4, 6))
        for i, geom in enumerate(self.geoms):
            pose = LegPose(
                lateral_m=lateral, height_m=float(cmd.body_raise_m), yaw_rad=float(cmd.steering_rad[i])
            )
            try:
                out[i] = clip_to_stroke(leg_ik(pose, geom), geom)
            except Exception:  # noqa: BLE001 - unreachable pose: hold the previous targets for this leg
                self.command_errors["leg_ik"] += 1
                prev = self.cyl_target_m
                out[i] = prev[i] if prev is not None else self.cyl_pos_m[i]
        return out

    # ---- 7. commands ------------------------------------------------------------------------------
    def send_commands(self, state: CycleState, mode: Mode) -> None:
        codec, cc = self.codec, self.can_cfg
        for w in range(1, 5):
            dev = f"drive{w}"
            cw = self.master.controlword(dev)
            torque = (
                float(state.torque_nm[w - 1])
                if self.master.nodes[dev].state.value == "operation_enabled"
                else 0.0
            )
            self._send(cc.drives.bus, codec.encode_drive_command, codec.drive_node(w), cw, torque)
        if self.cyl_target_m is not None:
            for leg in range(1, 5):
                for c in range(1, 7):
                    cw = self.master.controlword(f"leg{leg}.cyl{c}")
                    pos = float(self.cyl_target_m[leg - 1, c - 1])
                    self._send(
                        cc.cylinders.bus, codec.encode_cylinder_command, codec.cylinder_node(leg, c), cw, pos
                    )
        else:  # positions unknown yet: advance the state machines only after positions are known
            for leg in range(1, 5):
                for c in range(1, 7):
                    self.master.controlword(f"leg{leg}.cyl{c}")
        cmd = state.command or self.last_command
        behaviour = STATUS_BEHAVIOUR.get(cmd.behaviour, "other") if cmd is not None else "track"
        if mode is not Mode.RUNNING:
            behaviour = "hold"
        self._send(
            cc.gateway.bus,
            codec.encode_gateway_status,
            self.status_mode(mode),
            int(cmd.gamma) if cmd is not None else 0,
            behaviour,
            min(float(cmd.solve_s), 6.5) if state.command is not None else 0.0,
            bool(cmd.solver_ok) if cmd is not None else True,
        )
        self.pump()
        if state.last_feedback_wall_s is not None:
            self.log.feedback_to_command_s.append(time.perf_counter() - state.last_feedback_wall_s)

    def _send(self, bus: str, encode: Callable[..., can.Message], *args: Any) -> None:
        try:
            self.buses.send(bus, encode(*args))
        except ValueError:  # encoder refused (out of range): counted, nothing sent
            self.command_errors["encode"] += 1

    def status_mode(self, mode: Mode) -> str:
        """Supervisor mode -> GATEWAY_STATUS Mode enumeration."""
        if mode is Mode.RUNNING:
            return "running"
        if mode is Mode.STARTING:
            return "ready" if self.master.all_enabled else "init"
        if mode is Mode.SAFE_STOP:
            return "fault" if any(r.startswith("fault:") for r in self.supervisor.stop_reasons) else "stopped"
        return "stopped"

    # ---- 8. status --------------------------------------------------------------------------------
    def status(self) -> dict:
        """The status message (JSON on bitnaza/gateway/status; docs/service.md)."""
        cmd = self.last_command
        err = cmd.tracking_error if cmd is not None else np.full(3, np.nan)
        sched = getattr(self, "scheduler", None)

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "schema_version": 1,
            "t_s": self.now_s,
            "mission_t_s": self.mission_t_s,
            "stamp_clock_s": self.perception_now_s,
            "s_m": self.robot_s_m(),
            "cycle": self.cycles,
            "mode": self.supervisor.mode.value,
            "causes": list(self.supervisor.causes),
            "stop_reasons": list(self.supervisor.stop_reasons),
            "safe_stops": self.supervisor.safe_stops,
            "gamma": int(cmd.gamma) if cmd is not None else 0,
            "behaviour": cmd.behaviour if cmd is not None else "",
            "tracking_error": {
                "x_m": num(err[0]),
                "y_m": num(err[1]),
                "yaw_deg": num(math.degrees(err[2])) if math.isfinite(err[2]) else None,
            },
            "solve_ms": float(cmd.solve_s) * 1e3 if cmd is not None else None,
            "solver_ok": bool(cmd.solver_ok) if cmd is not None else None,
            "deadline_misses": int(sched.deadline_misses) if sched is not None else 0,
            "frame_errors": dict(self.codec.errors),
            "obstacle_rejects": dict(self.obstacles.rejected),
            "obstacles_accepted": self.obstacles.accepted,
            "perception_alive": self.obstacles.perception_alive,
            "nodes_enabled": self.master.all_enabled,
            "faulted_nodes": self.master.faulted,
        }

    def robot_s_m(self) -> float | None:
        """The robot's arc length along the scenario path, m (None before the first INS frame)."""
        if not self.estimator.has_ins:
            return None
        x = self.estimator.state()
        return float(self.scenario.path.project(float(x[0]), float(x[1]))[0])

    def publish_status(self) -> None:
        if self.zenoh is None or self.now_s - self._last_status_s < self.cfg.status_period_s - 1e-9:
            return
        self._last_status_s = self.now_s
        self.zenoh.publish_status(self.status())

    # ---- the whole cycle --------------------------------------------------------------------------
    def cycle(self, tick: CycleTick) -> Mode:
        """One control period: steps 1-8."""
        self.now_s = tick.t_s
        self.cycles += 1
        state = CycleState(tick)
        self.send_sync(tick.t_s)
        self.collect(state)
        self.update_leg_poses()
        self.poll_zenoh(tick)
        mode = self.supervise()
        self.decide(state, mode)
        self.send_commands(state, mode)
        self.publish_status()
        self._record(state, mode)
        return mode

    def _record(self, state: CycleState, mode: Mode) -> None:
        lg = self.log
        lg.t_s.append(self.now_s)
        lg.mission_t_s.append(self.mission_t_s)
        lg.mode.append(mode.value)
        lg.x.append(self.estimator.state(self.now_s) if self.estimator.has_ins else np.full(10, np.nan))
        lg.u_nm.append(state.torque_nm.copy())
        cmd = state.command
        lg.gamma.append(int(cmd.gamma) if cmd is not None else 0)
        lg.behaviour.append(cmd.behaviour if cmd is not None else "hold")
        lg.solve_s.append(float(cmd.solve_s) if cmd is not None else math.nan)
        lg.solver_ok.append(bool(cmd.solver_ok) if cmd is not None else True)
        lg.tracking_error.append(
            np.asarray(cmd.tracking_error, float) if cmd is not None else np.full(3, np.nan)
        )
        poses = self.estimator.poses
        lg.track_m.append(poses.track_m if poses is not None else math.nan)
        lg.body_raise_m.append(poses.body_raise_m if poses is not None else math.nan)

    @property
    def shutdown_done(self) -> bool:
        """Shutdown finished: drives disabled, or 1 s past the ramp without every node confirming."""
        if self._shutdown_start_s is None:
            return False
        return self.disabled or self.now_s - self._shutdown_start_s > self.cfg.shutdown_ramp_s + 1.0

    @property
    def disabled(self) -> bool:
        """After shutdown: every node left OPERATION ENABLED."""
        return not self.master.want_enabled and self.master.all_disabled

    def frame_errors(self) -> int:
        """Total frames the codec dropped, plus encoder refusals."""
        return int(sum(self.codec.errors.values()) + self.command_errors["encode"])
