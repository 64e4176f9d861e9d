"""The plant emulator on the bus: 4 wheel drives, 24 cylinders and the SPAN INS around ``PlantPhysics``.

Frame handling (docs/plant-emulator.md):

- NMT (0x000) on a wire applies to the nodes on that wire; RPDOs are accepted only in NMT OPERATIONAL and
  are buffered until the next SYNC (CiA 301 synchronous RPDOs, transmission type 1).
- SYNC: the buffered RPDOs take effect, then the synchronous TPDOs of the nodes on that wire are sampled
  and sent (drives: TPDO1 statusword + torque actual, TPDO2 velocity + position actual; cylinders: TPDO1).
  With the ``lockstep`` clock the first SYNC of a period (on any wire) also advances the plant by exactly
  one control period before the TPDOs are sampled; with ``realtime`` the plant follows the wall clock.
- Heartbeats (0x700 + node) every heartbeat period of plant time, boot-up messages at start and after
  an NMT reset, EMCY (0x080 + node) when a node faults (RPDO timeout, code 0x8250) and when its fault is
  reset (code 0x0000).
- INS: INSPVACMP (fast packet), PGN 129025 and 129026 at their rates of plant time.
- SDO (0x600 + node -> 0x580 + node): every node answers from its object dictionary, read from its EDS
  (``eds/``, :mod:`plant_emulator.sdo`): identity, heartbeat time, PDO communication and mapping, mode of
  operation. Heartbeats follow each node's 0x1017, TPDOs its TPDO communication and mapping objects.

Everything the bus brings is decoded by the CAN codec; a bad frame is counted (``codec.errors``,
``stats``) and dropped, never raised. The emulator runs either as a ``run()`` loop or, inside one process
(python-can ``virtual`` buses), by calling :meth:`poll` from the caller's loop.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable
from typing import Any

import can
import numpy as np

from hil_gateway.can.buses import BusSet
from hil_gateway.can.cia402 import COB_SDO_RX, Cia402State, EmcyCode, NmtState, OdIndex, sdo_rx_id, sdo_tx_id
from hil_gateway.can.codec import Codec, Decoded
from hil_gateway.can.config import CanConfig
from hil_gateway.can.eds import CYLINDER_EDS, CYLINDER_PDOS, DRIVE_EDS, DRIVE_PDOS, eds_dir
from hil_gateway.model.params import RobotParams
from hil_gateway.world.geodesy import EnuOrigin
from plant_emulator.clock import LockstepClock, RealtimeClock, make_clock
from plant_emulator.config import EmulatorConfig, EmulatorConfigError
from plant_emulator.cylinder import CylinderConfig, CylinderDrive
from plant_emulator.devices import advance_with_drives, plant_models
from plant_emulator.drive import WheelDrive
from plant_emulator.ins import InsModel, InsSolution
from plant_emulator.physics import PlantPhysics
from plant_emulator.profile import DEFAULT_PLANT_PROFILE, PlantProfile, load_plant_profile
from plant_emulator.sdo import CanopenNode

log = logging.getLogger(__name__)

CHUNK_S = 0.005  # plant integration chunk (see _advance_to), s
SKIP_LOG_INTERVAL_S = 1.0  # a realtime plant that skips time logs it at most once per this plant time, s

# CiA 301 error register (0x1001): bit 0 generic, 1 current, 2 voltage, 3 temperature, 4 communication


def error_register(error_code: int) -> int:
    """Error register (0x1001) that goes with a CiA 301 / 402 emergency error code (0 for "no error")."""
    if error_code == EmcyCode.NO_ERROR:
        return 0
    group = {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x10}.get(error_code >> 12, 0x00)
    return 0x01 | group


def check_consistency(can_cfg: CanConfig, params: RobotParams) -> None:
    """Raise EmulatorConfigError when the ``[can]`` scaling contradicts the robot parameters.

    The reducer ratio is in both files (``[can.drives] gear_ratio`` for the encoder scaling,
    robot.toml ``wheel.gear_ratio`` for k_i and J_w); they describe the same gearbox.
    """
    if abs(can_cfg.drives.gear_ratio - params.gear_ratio) > 1e-9 * params.gear_ratio:
        raise EmulatorConfigError(
            f"{can_cfg.drives.gear_ratio:g} differs from the robot's wheel.gear_ratio = "
            f"{params.gear_ratio:g}: both describe the same reducer",
            table="can.drives",
            key="gear_ratio",
        )


Wire = tuple[str, str]


class Emulator:
    """The 28 actuator nodes and the INS on the configured buses, driven by :class:`PlantPhysics`.

    Args:
        can_cfg: the ``[can]`` configuration (node ids, buses, scaling, control period, INS rates).
        params: robot parameters.
        scenario: the world (surface, start, path, grades, obstacles, origin).
        buses: send/recv by bus name (a ``BusSet``, e.g. ``CanBuses``); the emulator does not close it.
        config: the ``[emulator]`` options.
        codec: the CAN codec (default: ``Codec(can_cfg)``).
        on_period: optional callback ``f(emulator)`` after every control period of plant time (e.g. the
            perception stand-in).
        plant: the plant profile (default: ``DEFAULT_PLANT_PROFILE``): model mismatch, drive, cylinder and
            INS imperfections (``plant_emulator.devices.plant_models``).
        seed: the run's seed for every random model (default: ``[emulator] ins_seed``).
    """

    def __init__(
        self,
        can_cfg: CanConfig,
        params: RobotParams,
        scenario: Any,
        buses: BusSet,
        config: EmulatorConfig | None = None,
        codec: Codec | None = None,
        on_period: Callable[[Emulator], None] | None = None,
        plant: PlantProfile | None = None,
        seed: int | None = None,
    ) -> None:
        check_consistency(can_cfg, params)
        self.cfg = can_cfg
        self.config = config or EmulatorConfig()
        self.params = params
        self.scenario = scenario
        self.buses = buses
        self.codec = codec or Codec(can_cfg)
        self.on_period = on_period
        self.period_s = can_cfg.control_period_s
        self.clock: RealtimeClock | LockstepClock = make_clock(self.config.clock, self.period_s)
        self.stats: Counter = Counter()

        c = self.config
        if c.origin_lat_deg is not None:
            origin = EnuOrigin(c.origin_lat_deg, c.origin_lon_deg, c.origin_height_m or 0.0)
        else:
            lat, lon, h = getattr(scenario, "origin", (39.970, 116.316, 50.0))
            origin = EnuOrigin(lat, lon, h)
        # the profile and the seed give the plant's models; [emulator] settings replace the profile's
        self.plant = plant if plant is not None else load_plant_profile(DEFAULT_PLANT_PROFILE)
        self.models = plant_models(
            params, self.plant, c.ins_seed if seed is None else seed, can_cfg, origin, self.config
        )
        plant_params = self.models.params

        x0 = np.asarray(scenario.initial_state, float).copy()
        if self.config.start == "rest":
            x0[3:] = 0.0
        self.physics = PlantPhysics(
            plant_params,
            scenario,
            self.config.dt_s,
            self.models.physics_options,
            initial_state=x0,
        )

        d = can_cfg.drives
        self.drives = [
            WheelDrive(node_id=n, config=self.models.drive, ripple_phase_rad=self.models.ripple_phases_rad[i])
            for i, n in enumerate(d.nodes)
        ]
        lp = plant_params.leg
        cyl_cfg = CylinderConfig(
            velocity_limit_m_s=lp.cylinder_speed_max_mps,
            stroke_min_m=lp.stroke_min_m,
            stroke_max_m=lp.stroke_max_m,
            position_resolution_m=1.0 / can_cfg.cylinders.increments_per_m,
            rpdo_timeout_s=self.config.cylinder_rpdo_timeout_s,
        )
        start_pos = self.physics.cylinder_positions_m
        self.cylinders = [
            [
                CylinderDrive(
                    node_id=n, leg=li + 1, index=ci + 1, config=cyl_cfg, hold_m=float(start_pos[li, ci])
                )
                for ci, n in enumerate(leg)
            ]
            for li, leg in enumerate(can_cfg.cylinders.nodes)
        ]
        self._targets_dirty = True

        self.ins = InsModel(self.models.ins)
        self.last_ins: InsSolution | None = None
        self._cog_sid = 0

        self._wire_drives: Wire = can_cfg.buses[d.bus].physical_key
        self._wire_cyl: Wire = can_cfg.buses[can_cfg.cylinders.bus].physical_key
        self._sync_count: Counter = Counter()
        self._sync_wires: list[Wire] = list(dict.fromkeys(self._wire(b) for b in can_cfg.sync_buses()))
        self._periods = 0  # lockstep: control periods the plant has advanced
        self._next_period_s = self.period_s
        self._hb_period_s: dict[int, float] = {}  # producer heartbeat time per node (0x1017), s; 0: off
        self._next_hb: dict[int, float] = {}
        self._hb_due_s = 0.0  # earliest next heartbeat of any node, s (-inf: recompute)
        self.canopen: dict[int, CanopenNode] = {}
        # (physical wire, SDO request COB-ID) -> node: a node answers SDO on its own wire only
        self._sdo_routes: dict[tuple[Wire, int], WheelDrive | CylinderDrive] = {}
        self._make_canopen_nodes()
        self._next_status_s = c.status_period_s if c.status_period_s > 0 else math.inf
        self._started = False
        self.max_lag_s = 0.0  # realtime: largest lag of plant time behind wall time seen, s
        self._skip_logged_s = -math.inf  # plant time of the last "fell behind" log line, s
        if c.auto_start:
            for node in self._all_nodes():
                node.nmt.state = NmtState.OPERATIONAL

    def _make_canopen_nodes(self) -> None:
        """Object dictionary + SDO server of every node (from the EDS files), heartbeat schedule."""
        folder = eds_dir()
        cfg = self.cfg
        for node in self._all_nodes():
            is_drive = isinstance(node, WheelDrive)
            period = cfg.drives.heartbeat_period_s if is_drive else cfg.cylinders.heartbeat_period_s
            co = CanopenNode.from_eds(
                folder / (DRIVE_EDS if is_drive else CYLINDER_EDS),
                node.node_id,
                DRIVE_PDOS if is_drive else CYLINDER_PDOS,
                nmt_state=lambda n=node: n.nmt.state,
                on_mode=lambda mode, n=node: self._set_mode(n, mode),
                on_heartbeat=lambda period_s, n=node: self._set_heartbeat(n, period_s),
            )
            co.set_default(OdIndex.PRODUCER_HEARTBEAT_TIME, 0, round(period * 1e3))
            if is_drive:
                co.set_default(OdIndex.MOTOR_RATED_TORQUE, 0, round(cfg.drives.rated_torque_nm * 1e3))
            node.mode_of_operation = co.mode
            self.canopen[node.node_id] = co
            self._hb_period_s[node.node_id] = period
            self._next_hb[node.node_id] = 0.0
            wire = self._wire_drives if is_drive else self._wire_cyl
            self._sdo_routes[(wire, sdo_rx_id(node.node_id))] = node

    def _set_mode(self, node: WheelDrive | CylinderDrive, mode: int) -> None:
        node.mode_of_operation = mode
        self.stats["mode_changes"] += 1

    def _set_heartbeat(self, node: WheelDrive | CylinderDrive, period_s: float) -> None:
        self._hb_period_s[node.node_id] = period_s
        self._next_hb[node.node_id] = self.t_s + period_s
        self._hb_due_s = -math.inf

    def _reset_canopen(self, node: WheelDrive | CylinderDrive) -> None:
        """NMT reset of ``node``: its object dictionary back to the defaults (mode, heartbeat, PDOs)."""
        co = self.canopen[node.node_id]
        co.reset()
        node.mode_of_operation = co.mode
        self._hb_period_s[node.node_id] = int(co.od.value(OdIndex.PRODUCER_HEARTBEAT_TIME)) * 1e-3
        self._hb_due_s = -math.inf

    def _on_sdo(self, bus: str, node: WheelDrive | CylinderDrive, msg: can.Message) -> None:
        co = self.canopen[node.node_id]
        co.store_tpdo_values()  # what the TPDOs carried, then the live values over them
        co.od.set(OdIndex.STATUSWORD, 0, node.sm.statusword())
        co.od.set(OdIndex.ERROR_REGISTER, 0, error_register(node.sm.error_code))
        answer = co.handle_sdo(bytes(msg.data))
        self.stats["sdo_rx"] += 1
        if answer is not None:
            reply = can.Message(arbitration_id=sdo_tx_id(node.node_id), data=answer, is_extended_id=False)
            self.stats["tx:sdo"] += self.buses.send(bus, reply)

    # ---- public ---------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Plant time, s."""
        return self.physics.t_s

    def start(self) -> None:
        """Send the boot-up messages of all nodes (done by the first :meth:`poll` if not called)."""
        if self._started:
            return
        self._started = True
        if isinstance(self.clock, RealtimeClock):
            self.clock.restart()  # plant time 0 = the moment the nodes boot
        for node in self._all_nodes():
            self._boot_up(node)

    def poll(self, timeout_s: float = 0.0) -> int:
        """Handle every frame waiting on the buses (wait up to ``timeout_s`` for the first); with the
        realtime clock also advance the plant to the wall clock. Returns the number of frames handled."""
        self.start()
        n = 0
        item = self.buses.recv(timeout_s)
        while item is not None:
            self.handle(*item)
            n += 1
            item = self.buses.recv(0.0)
        if self.clock.mode == "realtime":
            self._advance_realtime()
        return n

    def _advance_realtime(self, now: bool = False) -> None:
        """Follow the wall clock, at most one control period per call so the bus keeps being served; a
        plant that cannot keep up falls behind (``max_lag_s`` records by how much).

        Without ``now`` (idle polling) only whole 5 ms chunks are integrated (cheap: one casadi call per
        chunk); ``now`` (a SYNC arrived) brings the plant to the current wall time exactly.
        """
        target = self.clock.target_time_s()
        lag = target - self.t_s
        self.max_lag_s = max(self.max_lag_s, lag)
        if lag > self.config.realtime_max_lag_s and isinstance(self.clock, RealtimeClock):
            skip = lag - self.config.realtime_max_lag_s  # time the plant could not simulate: skipped
            self.clock.skip(skip)
            self.ins.skip(skip)  # the GNSS clock keeps the wall clock's pace (InsModel.skip)
            self.stats["lag_skipped_ms"] += round(skip * 1e3)
            if self.t_s - self._skip_logged_s >= SKIP_LOG_INTERVAL_S:  # at most one line a second
                self._skip_logged_s = self.t_s
                log.warning(
                    "realtime plant %.0f ms behind the wall clock at plant time %.2f s: %.0f ms skipped "
                    "(%d ms in all so far)",
                    lag * 1e3,
                    self.t_s,
                    skip * 1e3,
                    self.stats["lag_skipped_ms"],
                )
            target -= skip
        if not now:
            target = math.floor(target / CHUNK_S + 1e-9) * CHUNK_S
        self._advance_to(min(target, self.t_s + self.period_s))

    def run(self, duration_s: float | None = None, should_stop: Callable[[], bool] | None = None) -> None:
        """Serve the bus until ``duration_s`` of plant time passed or ``should_stop()`` is True."""
        self.start()
        while not (should_stop and should_stop()):
            if duration_s is not None and self.t_s >= duration_s - 1e-9:
                break
            self.poll(self._idle_wait_s())
            if self.t_s >= self._next_status_s:
                self._next_status_s += self.config.status_period_s
                log.info("%s", self.status_line())

    def _idle_wait_s(self) -> float:
        """How long ``run`` may wait for a frame: lockstep 50 ms; realtime until the plant's next 5 ms chunk
        is due (at most 5 ms), so an idle plant wakes up four times a period, not every millisecond."""
        if self.clock.mode != "realtime":
            return 0.05
        due = (math.floor(self.t_s / CHUNK_S + 1e-9) + 1) * CHUNK_S - self.clock.target_time_s()
        return min(max(due, 0.0), CHUNK_S)

    def status_line(self) -> str:
        """One line: plant time, pose, speed, node states, collisions, slip, error counts."""
        x = self.physics.state
        states = Counter(d.sm.state.value for d in self.drives)
        return (
            f"t={self.t_s:.2f}s X={x[0]:.2f} Y={x[1]:.2f} psi={math.degrees(x[2]):.1f}deg vx={x[3]:.2f}m/s "
            f"drives={dict(states)} collisions={self.physics.collisions} "
            f"max_slip={self.physics.max_abs_slip:.3f} max_lag={self.max_lag_s * 1e3:.1f}ms "
            f"codec_errors={dict(self.codec.errors)} stats={dict(self.stats)}"
        )

    def handle(self, bus: str, msg: can.Message) -> None:
        """Decode and act on one received frame. Never raises for bad input (counted in ``stats``)."""
        self.stats["rx"] += 1
        if not msg.is_extended_id and COB_SDO_RX < msg.arbitration_id <= COB_SDO_RX + 0x7F:
            node = (
                self._sdo_routes.get((self._wire(bus), msg.arbitration_id)) if bus in self.cfg.buses else None
            )
            if node is not None and not msg.is_remote_frame and not msg.is_error_frame:
                try:
                    self._on_sdo(bus, node, msg)
                except Exception as exc:  # noqa: BLE001 - a bad frame must never stop the plant
                    self.stats["handler_error:sdo"] += 1
                    log.warning("SDO frame on bus %s not handled: %s", bus, exc)
                return
        d = self.codec.decode(msg, bus)
        if d is None:
            self.stats["rx_dropped"] += 1
            return
        try:
            self._dispatch(d)
        except Exception as exc:  # noqa: BLE001 - a bad frame must never stop the plant
            self.stats[f"handler_error:{d.kind}"] += 1
            log.warning("frame %s from bus %s not handled: %s", d.frame, bus, exc)

    def close(self) -> None:
        """Nothing to release besides the buses, which belong to the caller."""

    # ---- frame dispatch -------------------------------------------------------------------------
    def _wire(self, bus: str) -> Wire:
        return self.cfg.buses[bus].physical_key

    def _dispatch(self, d: Decoded) -> None:
        kind = d.kind
        if kind == "sync":
            self._on_sync(self._wire(d.bus))
        elif kind == "drive_command":
            drive = self.drives[d.index[0] - 1]
            if not drive.receive_rpdo(int(d.signals["controlword"]), float(d.signals["torque_nm"]), self.t_s):
                self.stats["rpdo_ignored_not_operational"] += 1
        elif kind == "cylinder_command":
            leg, cyl = d.index
            c = self.cylinders[leg - 1][cyl - 1]
            if not c.receive_rpdo(int(d.signals["controlword"]), float(d.signals["position_m"]), self.t_s):
                self.stats["rpdo_ignored_not_operational"] += 1
        elif kind == "nmt":
            self._on_nmt(self._wire(d.bus), int(d.signals["command"]), int(d.signals["target_node"]))
        else:  # frames of other producers (gateway status, ...) are none of the plant's business
            self.stats[f"ignored:{kind}"] += 1

    def _on_nmt(self, wire: Wire, command: int, target: int) -> None:
        nodes: list[WheelDrive | CylinderDrive] = []
        if wire == self._wire_drives:
            nodes += self.drives
        if wire == self._wire_cyl:
            nodes += [c for leg in self.cylinders for c in leg]
        for node in nodes:
            was_fault = node.sm.state is Cia402State.FAULT
            node.nmt.boot_pending = False
            try:
                node.nmt_command(command, target)
            except ValueError:
                self.stats["bad_nmt_command"] += 1
                return
            if node.nmt.boot_pending:  # the command was a reset: power-on state, boot-up message
                self._reset_canopen(node)
                if isinstance(node, CylinderDrive):
                    node.hold_m = self._cylinder_actual(node)
                    self._targets_dirty = True
                self._boot_up(node)
                if was_fault:  # the fault is gone: EMCY "error reset"
                    node.emcy_queue.append(EmcyCode.NO_ERROR)
        self._push_targets()
        self._flush_emcy()

    def _on_sync(self, wire: Wire) -> None:
        """SYNC on ``wire``: its nodes' buffered RPDOs take effect and its TPDOs go out.

        Lockstep: the plant advances one period once the SYNC of that period arrived on every actuator
        wire (frames on different wires may overtake each other; waiting for all keeps runs deterministic),
        and the TPDOs of all wires are sent after the advance.
        """
        self.stats["sync"] += 1
        self._sync_count[wire] += 1
        self._latch(wire)
        if isinstance(self.clock, LockstepClock):
            if min(self._sync_count[w] for w in self._sync_wires) > self._periods:
                self._periods += 1
                self.clock.on_sync()
                self._advance_to(self._periods * self.period_s)
                for w in self._sync_wires:
                    self._send_tpdos(w)
        else:
            self._advance_realtime(now=True)
            self._send_tpdos(wire)

    # ---- device <-> plant -----------------------------------------------------------------------
    def _latch(self, wire: Wire | None) -> None:
        """Buffered RPDOs take effect for the nodes on ``wire`` (None: all)."""
        if wire is None or wire == self._wire_drives:
            for drive in self.drives:
                drive.sync()
        if wire is None or wire == self._wire_cyl:
            pos = self.physics.cylinder_positions_m
            for li, leg in enumerate(self.cylinders):
                for ci, c in enumerate(leg):
                    before = c.target_m
                    c.sync(float(pos[li, ci]))
                    if c.target_m != before:
                        self._targets_dirty = True
        self._push_targets()
        self._flush_emcy()

    def _push_targets(self) -> None:
        if self._targets_dirty:
            t = np.array([[c.target_m for c in leg] for leg in self.cylinders])
            self.physics.set_cylinder_targets(t)
            self._targets_dirty = False

    def _cylinder_actual(self, c: CylinderDrive) -> float:
        return float(self.physics.cylinder_positions_m[c.leg - 1, c.index - 1])

    def _advance_to(self, t_target_s: float) -> None:
        """Step the plant (drives, cylinders, physics, heartbeats, INS) up to ``t_target_s``.

        In chunks of up to ``CHUNK_S`` (5 ms, ending on the control-period grid): the RPDO watchdogs are
        checked at chunk starts (5 ms resolution); torque slews, encoders, heartbeats and INS per 1 ms step.
        """
        ph = self.physics
        dt = ph.dt_s
        chunk = max(1, round(CHUNK_S / dt))
        per_period = max(1, round(self.period_s / dt))
        while ph.t_s + 0.5 * dt < t_target_s:
            now = ph.t_s
            for drive in self.drives:
                if drive.check_timeout(now):
                    self._log_timeout("drive", drive)
            pos = ph.cylinder_positions_m
            for li, leg in enumerate(self.cylinders):
                for ci, c in enumerate(leg):
                    if c.check_timeout(now, float(pos[li, ci])):
                        self._targets_dirty = True
                        self._log_timeout("cylinder", c)
            self._push_targets()
            self._flush_emcy()
            k = ph.steps
            m = min(round((t_target_s - now) / dt), chunk - k % chunk, per_period - k % per_period)
            m = max(1, m)
            xs = advance_with_drives(ph, self.drives, m)
            for j in range(1, m + 1):
                self._periodic((k + j) * dt, xs[j])

    def _log_timeout(self, group: str, node: WheelDrive | CylinderDrive) -> None:
        self.stats[f"rpdo_timeout:{group}"] += 1
        log.warning("%s node %d: RPDO timeout, FAULT (EMCY 0x%04X)", group, node.node_id, node.sm.error_code)

    def _flush_emcy(self) -> None:
        """Send the EMCY frames the nodes queued (fault: its code; fault reset: 0x0000)."""
        for node in self._all_nodes():
            while node.emcy_queue:
                code = node.emcy_queue.pop(0)
                register = error_register(code)
                self._send(
                    self._bus_of(node),
                    lambda n=node.node_id, c=code, r=register: self.codec.encode_emcy(n, c, r),
                    "emcy",
                )

    def _periodic(self, t: float, state: np.ndarray) -> None:
        """Heartbeats, INS outputs and the per-period hook due at plant time ``t`` (plant ``state`` then)."""
        if t + 1e-9 >= self._hb_due_s:
            self._send_heartbeats(t)
        ph = self.physics
        for name, sol in self.ins.measure(t, state, ph.grade_rad, ph.elevation_m):
            self._send_ins(name, sol)
        if t + 1e-9 >= self._next_period_s:
            self._next_period_s += self.period_s
            if self.on_period is not None:
                try:
                    self.on_period(self)
                except Exception as exc:  # noqa: BLE001 - a hook must not stop the plant
                    self.stats["on_period_error"] += 1
                    log.warning("on_period hook failed: %s", exc)

    def _send_heartbeats(self, t: float) -> None:
        """The heartbeat of each node whose producer heartbeat time (0x1017) is due at ``t``, in one send
        per bus."""
        due: dict[str, list[can.Message]] = {}
        for node in self._all_nodes():
            n = node.node_id
            period = self._hb_period_s[n]
            if period > 0 and t + 1e-9 >= self._next_hb[n]:
                self._next_hb[n] += period * max(1, math.floor((t - self._next_hb[n]) / period) + 1)
                try:
                    msg = self.codec.encode_heartbeat(n, int(node.nmt.state))
                except ValueError:
                    self.stats["encode_error:heartbeat"] += 1
                    continue
                due.setdefault(self._bus_name(node), []).append(msg)
        for bus, msgs in due.items():
            self.stats["tx:heartbeat"] += self.buses.send(bus, msgs)
        nxt = [self._next_hb[n] for n, period in self._hb_period_s.items() if period > 0]
        self._hb_due_s = min(nxt, default=math.inf)

    def _send_ins(self, name: str, sol: InsSolution) -> None:
        self.last_ins = sol if name == "inspvacmp" else self.last_ins
        if name == "inspvacmp":
            self._send(
                "ins",
                lambda: self.codec.encode_ins_pva(**sol.inspvacmp_fields()),
                "inspvacmp",
            )
        elif name == "position_rapid":
            self._send(
                "ins", lambda: self.codec.encode_gnss_position(sol.lat_deg, sol.lon_deg), "position_rapid"
            )
        else:
            sid = self._cog_sid
            self._cog_sid = (self._cog_sid + 1) % 253
            self._send(
                "ins", lambda: self.codec.encode_gnss_cog_sog(sol.cog_rad, sol.sog_mps, sid), "cog_sog"
            )

    def _send_tpdos(self, wire: Wire) -> None:
        """Every node's TPDOs for the SYNC on ``wire``, in one ``send`` per bus (one system call on
        SocketCAN)."""
        t = self.t_s
        out: dict[str, list[can.Message]] = {}
        if wire == self._wire_drives:
            for drive in self.drives:
                if not drive.nmt.pdo_enabled:
                    continue
                tp = drive.sample(t)
                n = drive.node_id
                self._node_tpdos(
                    drive,
                    lambda n=n, tp=tp: [
                        self.codec.encode_drive_status(n, tp.statusword, tp.torque_actual_nm),
                        self.codec.encode_drive_motion(n, tp.wheel_speed_rad_s, tp.wheel_angle_rad),
                    ],
                    out,
                )
        if wire == self._wire_cyl:
            pos = self.physics.cylinder_positions_m
            for li, leg in enumerate(self.cylinders):
                for ci, c in enumerate(leg):
                    if not c.nmt.pdo_enabled:
                        continue
                    tp = c.sample(float(pos[li, ci]))
                    n = c.node_id
                    self._node_tpdos(
                        c,
                        lambda n=n, tp=tp: [
                            self.codec.encode_cylinder_status(n, tp.statusword, tp.position_actual_m)
                        ],
                        out,
                    )
        for bus, frames in out.items():
            self.stats["tx:tpdo"] += self.buses.send(bus, frames)

    def _node_tpdos(
        self,
        node: WheelDrive | CylinderDrive,
        make: Callable[[], list[can.Message]],
        out: dict[str, list[can.Message]],
    ) -> None:
        """The node's TPDOs, added to ``out`` (by bus): the codec encodes the DBC frames (TPDO1, TPDO2,
        ...); the node's TPDO communication and mapping objects decide which go out and how they are
        packed."""
        try:
            msgs = make()
        except ValueError as exc:
            self.stats["encode_error:tpdo"] += 1
            log.debug("cannot encode tpdo: %s", exc)
            return
        node_co = self.canopen[node.node_id]
        cobs = node_co.passthrough_cobs()
        if len(msgs) <= len(cobs) and all(m.arbitration_id == cobs[i] for i, m in enumerate(msgs)):
            node_co.keep_tpdo_data([bytes(m.data) for m in msgs])  # the common case: EDS mapping
            out.setdefault(self._bus_name(node), []).extend(msgs)
            return
        frames = {i + 1: (m.arbitration_id, bytes(m.data)) for i, m in enumerate(msgs)}
        as_encoded = {frame: m for frame, m in zip(frames.values(), msgs, strict=True)}
        for cob, data in node_co.tpdo_frames(frames):
            # a TPDO as the codec built it goes out as that frame; a remapped one as a new frame
            m = as_encoded.get((cob, data)) or can.Message(
                arbitration_id=cob, data=data, is_extended_id=False
            )
            out.setdefault(self._bus_name(node), []).append(m)

    # ---- helpers --------------------------------------------------------------------------------
    def _all_nodes(self) -> list[WheelDrive | CylinderDrive]:
        return [*self.drives, *(c for leg in self.cylinders for c in leg)]

    def _bus_of(self, node: WheelDrive | CylinderDrive) -> str:
        return "cylinder" if isinstance(node, CylinderDrive) else "drive"

    def _bus_name(self, node: WheelDrive | CylinderDrive) -> str:
        return self.cfg.cylinders.bus if isinstance(node, CylinderDrive) else self.cfg.drives.bus

    def _boot_up(self, node: WheelDrive | CylinderDrive) -> None:
        node.nmt.boot_pending = False
        self._send(
            self._bus_of(node), lambda: self.codec.encode_heartbeat(node.node_id, NmtState.BOOT_UP), "boot_up"
        )

    def _send(self, group: str, make: Callable[[], can.Message | list[can.Message]], what: str) -> None:
        """Encode (``make``) and send on the bus of device group ``group``; errors are counted."""
        bus = {
            "drive": self.cfg.drives.bus,
            "cylinder": self.cfg.cylinders.bus,
            "ins": self.cfg.ins.bus,
        }[group]
        try:
            msgs = make()
        except ValueError as exc:
            self.stats[f"encode_error:{what}"] += 1
            log.debug("cannot encode %s: %s", what, exc)
            return
        sent = self.buses.send(bus, msgs)
        self.stats[f"tx:{what}"] += sent
