"""Frames -> state: decoding dispatch, stream ages, cylinder positions, leg forward kinematics, EMCY.

Steps 2-3 of the gateway cycle (docs/service.md): each decoded frame goes to the CiA 402 master
(statuswords, heartbeats) or the state estimator (INSPVACMP, wheel speeds), cylinder positions are kept
and turned into leg poses by ``leg_fk`` (-> track width, body raise, steering), and every feedback
stream's last arrival is kept for the supervisor's staleness rules.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Sequence
from typing import Any

import can
import numpy as np

from hil_gateway.can.buses import BusSet
from hil_gateway.estimation.estimator import InsSample, StateEstimator
from hil_gateway.estimation.gnss_clock import GnssClock
from hil_gateway.estimation.kalman import KalmanConfig, KalmanEstimator
from hil_gateway.model.stewart import LegFkSolver, LegGeometry, LegPose
from hil_gateway.service.can_monitor import CanMonitor
from hil_gateway.service.cia402_master import Cia402Master
from hil_gateway.service.record import CycleState
from hil_gateway.service.supervisor import MotionObservation, Observation
from hil_gateway.world.geodesy import EnuOrigin, geodetic_to_enu

QUIET_S = 0.05  # lockstep start-up: the plant has answered when the bus is quiet this long, s


def stream_names(n_legs: int = 4, n_cyl: int = 6) -> list[str]:
    """The feedback streams: drive<i>.status / .motion (TPDO1, TPDO2), leg<l>.cyl<c>, ins."""
    names = [f"drive{i}.{k}" for i in range(1, 5) for k in ("status", "motion")]
    names += [f"leg{leg}.cyl{c}" for leg in range(1, n_legs + 1) for c in range(1, n_cyl + 1)]
    return [*names, "ins"]


def make_estimator(
    scenario: Any, track_nominal_m: float, kind: str = "kalman", ins_position_std_m: float = 0.0
) -> StateEstimator | KalmanEstimator:
    """The state estimator in the scenario's local frame (ENU around its origin), yaw from its start.

    ``kind``: "kalman" (KalmanEstimator) or "raw" (StateEstimator), ``[service] estimator``.
    """
    origin = EnuOrigin(*scenario.origin)

    def to_local(lat: float, lon: float, h: float) -> tuple[float, float]:
        e, n = geodetic_to_enu(lat, lon, h, origin)[:2]
        return float(e), float(n)

    est: StateEstimator | KalmanEstimator
    if kind == "kalman":
        cfg = KalmanConfig(ins_position_std_m=ins_position_std_m) if ins_position_std_m > 0 else None
        est = KalmanEstimator(to_local, nominal_track_m=track_nominal_m, config=cfg)
    else:
        est = StateEstimator(to_local, nominal_track_m=track_nominal_m)
    est.set_initial_yaw(float(scenario.initial_state[2]))
    return est


def ins_sample(sig: dict[str, Any], arrival_s: float, clock: GnssClock | None) -> InsSample:
    """A decoded INSPVACMP's signals -> InsSample (measurement time from its GNSS time via ``clock``)."""
    measured = clock.update(float(sig["gps_week_time_s"]), arrival_s) if clock is not None else None
    return InsSample(
        t_s=arrival_s,
        lat_deg=float(sig["latitude_deg"]),
        lon_deg=float(sig["longitude_deg"]),
        height_m=float(sig["height_m"]),
        vel_north_mps=float(sig["vel_north_mps"]),
        vel_east_mps=float(sig["vel_east_mps"]),
        azimuth_rad=float(sig["azimuth_rad"]),
        azimuth_rate_radps=float(sig["azimuth_rate_radps"]),
        measured_t_s=measured,
        ins_status=int(sig["ins_status"]),
        position_type=int(sig["position_type"]),
    )


class Feedback:
    """What the gateway knows from the plant's frames.

    Args:
        codec: hil_gateway.can.codec.Codec (a bad frame decodes to None and is counted there).
        master: the CiA 402 master (statuswords, heartbeats).
        estimator: the state estimator (INS, wheel speeds, leg poses).
        geoms: the four legs' geometries (``leg_geometries``).
        timeouts: ``[service.timeouts]`` (ins_s, drive_s, cylinder_s), s.
        ins_every_cycle: the INS answers at the control rate (it is then awaited in lockstep).
        ins_latency_s: the INS's fixed delivery latency, s: GNSS time -> measurement time on the service
            clock (estimation.gnss_clock.GnssClock).

    Attributes:
        stream_timeout_s: stream -> allowed age, s.
        last_rx_s: stream -> cycle clock of its last frame, s.
        rx_this_cycle: streams that answered since ``start_cycle``.
        expected: streams awaited after each SYNC (those that answered the previous one).
        cyl_pos_m: (4, 6) cylinder positions, m (nan until reported).
        leg_poses: the legs' poses from ``leg_fk`` (None until all six positions are known).
        monitor: the CAN monitor every decoded frame passes (service.can_monitor): duplicate producers,
            foreign NMT / master frames, EMCY frames (``emcy``, ``emcy_counts`` are its ring and counts).
        errors: leg_fk failures (``errors["leg_fk"]``) and frames whose handling failed
            (``errors["apply:<frame kind>"]``: the frame is dropped, the loop goes on).
    """

    def __init__(
        self,
        codec: Any,
        master: Cia402Master,
        estimator: StateEstimator,
        geoms: list[LegGeometry],
        timeouts: Any,
        ins_every_cycle: bool,
        ins_latency_s: float = 0.0,
        monitor: CanMonitor | None = None,
    ) -> None:
        self.codec = codec
        self.monitor = monitor if monitor is not None else CanMonitor()
        self.master = master
        self.estimator = estimator
        self._fk = [LegFkSolver(g) for g in geoms]
        self.streams = stream_names()
        t = timeouts
        self.stream_timeout_s = {
            s: (t.ins_s if s == "ins" else t.drive_s if s.startswith("drive") else t.cylinder_s)
            for s in self.streams
        }
        self.ins_every_cycle = ins_every_cycle
        self.last_rx_s: dict[str, float] = {}
        self.rx_this_cycle: set[str] = set()
        self.expected: set[str] = set()
        self.cyl_pos_m = np.full((4, 6), np.nan)
        self.leg_poses: list[LegPose | None] = [None] * 4
        self._fk_input_m = np.full((4, 6), np.nan)  # the positions each leg's pose was computed from, m
        self.gnss_clock = GnssClock(latency_floor_s=ins_latency_s)
        self.errors: Counter = Counter()

    @classmethod
    def for_service(
        cls,
        codec: Any,
        master: Cia402Master,
        estimator: StateEstimator,
        geoms: list[LegGeometry],
        cfg: Any,
        ins_every_cycle: bool,
    ) -> Feedback:
        """Feedback with the ``[service]`` settings ``cfg`` (stream timeouts, INS latency, CAN monitor)."""
        monitor = CanMonitor(cfg.can_monitor)
        return cls(codec, master, estimator, geoms, cfg.timeouts, ins_every_cycle, cfg.ins_latency_s, monitor)

    def observation(
        self, now_s: float, perception_ok: bool, perception_needed: bool, motion: MotionObservation | None
    ) -> Observation:
        """What the supervisor sees at ``now_s``: stream ages, the nodes' states, the bus monitor's causes,
        with the perception and motion observations given."""
        return Observation(
            now_s=now_s,
            stream_age_s=self.ages(now_s),
            stream_timeout_s=self.stream_timeout_s,
            all_enabled=self.master.all_enabled,
            faulted_nodes=self.master.faulted,
            perception_ok=perception_ok,
            perception_needed=perception_needed,
            motion=motion,
            bus_causes=self.monitor.causes(now_s),
        )

    # ---- per cycle --------------------------------------------------------------------------------
    def start_period(self, now_s: float) -> None:
        """A control period begins (``now_s``: its cycle clock, s; before its SYNC): the monitor's
        per-period counts restart."""
        self.monitor.start_period(now_s)

    def apply_pending(self, buses: BusSet, now_s: float) -> None:
        """Apply every frame already received (lockstep, before a SYNC: late answers to the previous one,
        so they are never taken for answers to the next; that would leave the gateway a period behind)."""
        while (item := buses.recv(timeout_s=0.0)) is not None:
            self.apply(*item, now_s)

    def collect(
        self,
        buses: BusSet,
        state: CycleState,
        now_s: float,
        lockstep: bool,
        wait_s: float,
        coalesce_s: float = 0.0,
    ) -> None:
        """Read frames until every expected stream answered this SYNC or ``wait_s`` passed.

        Expected: the streams that answered the previous SYNC (INS only in lockstep at the control rate).
        Lockstep start-up (nothing expected yet): read until the bus has been quiet for QUIET_S.
        ``coalesce_s`` (> 0): once frames of this SYNC have come and more are expected, sleep that long
        before reading on, so the rest of the burst is read with one wake-up (ServiceConfig
        ``feedback_coalesce_s``); the arrival time of what came meanwhile is taken as the sleep's start.
        """
        self.rx_this_cycle = set()
        arrival = time.perf_counter()  # when the burst being read arrived (frames already waiting: now)
        end = arrival + wait_s
        fresh = False  # frames came since the last wait: the rest of their burst may still be on its way
        while True:
            # frames already received go first, without reading the clock (a system call in User-Mode
            # Linux, ~17 us): the clock is read once per burst, when the wait for it ends
            item = buses.recv(timeout_s=0.0)
            if item is None and fresh and coalesce_s > 0.0:  # once per burst
                fresh = False
                t_sleep = time.perf_counter()
                remaining = end - t_sleep
                if self.expected - self.rx_this_cycle and remaining > 0:
                    time.sleep(min(coalesce_s, remaining))
                    item = buses.recv(timeout_s=0.0)
                    if item is not None:
                        arrival = t_sleep
            if item is None:
                remaining = end - time.perf_counter()
                need = self.expected - self.rx_this_cycle
                if need and remaining > 0:
                    timeout = remaining
                elif lockstep and not self.expected and remaining > 0:
                    timeout = min(remaining, QUIET_S)
                else:
                    break
                item = buses.recv(timeout_s=timeout)
                if item is None:
                    if need and time.perf_counter() < end:
                        continue
                    break
                arrival = time.perf_counter()
            state.frames += 1
            fresh = True
            if self.apply(*item, now_s):
                state.last_feedback_wall_s = arrival
        self.expected = {s for s in self.rx_this_cycle if s != "ins" or (self.ins_every_cycle and lockstep)}

    # ---- frames -----------------------------------------------------------------------------------
    def apply(self, bus_name: str, msg: can.Message, now_s: float) -> bool:
        """Decode one frame and feed it to the monitor, master, estimator; True if it was feedback we use.

        Total: the codec never raises, and any failure in handling the decoded frame is counted
        (``errors["apply:<kind>"]``) and the frame dropped.
        """
        dec = self.codec.decode(msg, bus_name)
        if dec is None:
            return False
        try:
            return self._apply(dec, now_s)
        except Exception:  # noqa: BLE001 - one frame must never stop the loop
            self.errors[f"apply:{dec.kind}"] += 1
            return False

    def _apply(self, dec: Any, now_s: float) -> bool:
        kind, dev, sig = dec.kind, dec.device, dec.signals
        self.monitor.on_frame(kind, dev, sig, now_s)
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
            sample = ins_sample(sig, now_s, self.gnss_clock)
            self.estimator.on_ins(sample)
            accepts = getattr(self.estimator, "accepts_ins", None)
            # a solution the estimator does not fuse (INS not aligned, no usable position type) is no INS
            # feedback: the stream goes stale and the supervisor stops the robot (stale:ins)
            stream = "ins" if accepts is None or accepts(sample) else None
        elif kind == "heartbeat":
            if dev in self.master.nodes:
                self.master.on_heartbeat(dev, int(sig["state"]))
        if stream is None:
            return False
        self.last_rx_s[stream] = now_s
        self.rx_this_cycle.add(stream)
        return True

    def update_leg_poses(self) -> None:
        """Forward kinematics of each leg whose six cylinder positions are known -> the estimator."""
        for i, fk in enumerate(self._fk):
            pos = self.cyl_pos_m[i]
            if self.leg_poses[i] is not None and np.array_equal(pos, self._fk_input_m[i]):
                continue  # the same six positions as last time: the same pose
            if np.all(np.isfinite(pos)):
                try:
                    self.leg_poses[i] = fk.solve(pos, guess=self.leg_poses[i])
                    self._fk_input_m[i] = pos.copy()
                except Exception:  # noqa: BLE001 - FK not converging must not stop the loop
                    self.errors["leg_fk"] += 1
        if all(p is not None for p in self.leg_poses):
            ps = [p for p in self.leg_poses if p is not None]
            self.estimator.on_leg_poses(
                [p.lateral_m for p in ps], [p.height_m for p in ps], [p.yaw_rad for p in ps]
            )

    # ---- what is known ----------------------------------------------------------------------------
    @property
    def cylinders_known(self) -> bool:
        """Every cylinder has reported its position."""
        return bool(np.all(np.isfinite(self.cyl_pos_m)))

    def ages(self, now_s: float) -> dict[str, float]:
        """Stream -> time since its last frame, s (streams never seen are absent)."""
        return {s: now_s - t for s, t in self.last_rx_s.items()}

    def fresh(self, stream: str, now_s: float) -> bool:
        """The stream's last frame is at most its timeout old."""
        return now_s - self.last_rx_s.get(stream, -math.inf) <= self.stream_timeout_s[stream]

    def drives_usable(self, now_s: float, faulted: Sequence[str]) -> list[bool]:
        """Per wheel drive: its motion feedback is fresh and it is not faulted."""
        return [self.fresh(f"drive{i}.motion", now_s) and f"drive{i}" not in faulted for i in range(1, 5)]
