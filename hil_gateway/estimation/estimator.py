"""State estimate x (10,) = [X, Y, psi, vx, vy, r, w1..w4] (docs/architecture.md) from decoded feedback.

- Position: INS latitude/longitude (deg, as the codec and world.geodesy use them) -> local east/north
  (m) of the scenario origin (geodesy.geodetic_to_enu).
- Yaw: psi = pi/2 - azimuth (NovAtel azimuth is clockwise from north; psi is counter-clockwise from east).
- Yaw rate: r = -azimuth rate (same sign flip); if the INS gives no rate, the unwrapped azimuth
  difference between two samples divided by their time difference.
- Body velocities: the north/east velocity rotated into the body frame by psi (paper section 2.1):
  vx = vE cos psi + vN sin psi, vy = -vE sin psi + vN cos psi.
- Wheel speeds: the drives' velocity actual, as wheel angular speed, rad/s.
- Wheel poses: each leg's six cylinder positions through the Stewart forward kinematics (leg_fk):
  track width d = d0 + mean(front, rear) of the two lateral offsets, steering delta_i = pose yaw,
  body raise = mean pose height.

Between INS samples (and while a late INS sample is awaited, until the supervisor declares it stale)
the pose is dead-reckoned from the latest sample: X, Y advance by the N/E velocity times the sample's
age, psi by r times the age. In lockstep the age is normally 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class InsSample:
    """One decoded INSPVACMP, SI units.

    Attributes:
        t_s: service clock when it arrived, s.
        lat_deg, lon_deg: WGS84 latitude, longitude, deg (the codec's and geodesy's unit).
        height_m: ellipsoidal height, m.
        vel_north_mps, vel_east_mps: velocity, m/s.
        azimuth_rad: heading, clockwise from north, rad.
        azimuth_rate_radps: heading rate, clockwise positive, rad/s (None if not available).
        measured_t_s: service clock of the solution's measurement (its GNSS time, mapped by
            ``gnss_clock.GnssClock``), s; None if unknown. ``StateEstimator`` ignores it; the Kalman
            estimator fuses the sample at this time (latency compensation).
        ins_status: NovAtel INS status enumeration (3 = INS_SOLUTION_GOOD), None if not known.
        position_type: NovAtel position type enumeration (56 = INS_RTKFIXED), None if not known.
    """

    t_s: float
    lat_deg: float
    lon_deg: float
    height_m: float
    vel_north_mps: float
    vel_east_mps: float
    azimuth_rad: float
    azimuth_rate_radps: float | None = None
    measured_t_s: float | None = None
    ins_status: int | None = None
    position_type: int | None = None


@dataclass(frozen=True)
class WheelPoses:
    """Wheel poses from the cylinders (leg_fk).

    Attributes:
        track_m: track width d, m.
        steering_rad: (4,) steering angles delta_i, rad, W1..W4.
        body_raise_m: mean body raise above nominal clearance, m.
    """

    track_m: float
    steering_rad: np.ndarray
    body_raise_m: float


def yaw_from_azimuth(azimuth_rad: float) -> float:
    """psi (CCW from east, wrapped to (-pi, pi]) from a NovAtel azimuth (CW from north)."""
    return math.remainder(math.pi / 2.0 - azimuth_rad, 2.0 * math.pi)


def body_velocity(vel_north_mps: float, vel_east_mps: float, psi_rad: float) -> tuple[float, float]:
    """(vx, vy) in the body frame from north/east velocity and yaw."""
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    return vel_east_mps * c + vel_north_mps * s, -vel_east_mps * s + vel_north_mps * c


def wheel_poses_from_legs(
    lateral_m: Sequence[float], height_m: Sequence[float], yaw_rad: Sequence[float], nominal_track_m: float
) -> WheelPoses:
    """Track, steering, body raise from the four leg poses (W1 FL, W2 RL, W3 FR, W4 RR; lateral outward +)."""
    lat = np.asarray(lateral_m, dtype=float)
    front = lat[0] + lat[2]
    rear = lat[1] + lat[3]
    return WheelPoses(
        track_m=float(nominal_track_m + 0.5 * (front + rear)),
        steering_rad=np.asarray(yaw_rad, dtype=float).copy(),
        body_raise_m=float(np.mean(height_m)),
    )


@dataclass
class StateEstimator:
    """Keeps the latest decoded feedback and builds x (10,) on demand.

    Args:
        to_local: (lat_deg, lon_deg, height_m) -> (X east m, Y north m) in the scenario's local frame.
        nominal_track_m: d0, m.
    """

    to_local: Callable[[float, float, float], tuple[float, float]]
    nominal_track_m: float
    wheel_speed_radps: np.ndarray = field(default_factory=lambda: np.zeros(4))
    poses: WheelPoses | None = None
    _ins: InsSample | None = None
    _prev_ins: InsSample | None = None
    _r_fd: float = 0.0
    _last_psi: float | None = None

    def on_ins(self, sample: InsSample) -> None:
        if self._ins is not None and sample.t_s > self._ins.t_s:
            dt = sample.t_s - self._ins.t_s
            self._r_fd = -math.remainder(sample.azimuth_rad - self._ins.azimuth_rad, 2 * math.pi) / dt
        self._prev_ins, self._ins = self._ins, sample

    def on_wheel_speed(self, wheel_index: int, speed_radps: float) -> None:
        """Wheel i (0..3 for W1..W4) angular speed, rad/s."""
        self.wheel_speed_radps[wheel_index] = speed_radps

    def on_torque(self, u_nm: object, t_s: float) -> None:
        """The applied motor torques (not used: this estimator has no process model)."""

    @property
    def healthy(self) -> bool:
        """Always True: this estimator has no covariance to judge itself by."""
        return True

    @property
    def position_std_m(self) -> float:
        """Not known (nan): no covariance."""
        return math.nan

    @property
    def covariance(self) -> np.ndarray:
        """Not known: (8, 8) nan (the Kalman filter's P has this shape; this estimator has none)."""
        return np.full((8, 8), np.nan)

    def on_leg_poses(self, lateral_m, height_m, yaw_rad) -> None:
        self.poses = wheel_poses_from_legs(lateral_m, height_m, yaw_rad, self.nominal_track_m)

    @property
    def has_ins(self) -> bool:
        return self._ins is not None

    def state(self, now_s: float | None = None) -> np.ndarray:
        """x (10,) at ``now_s`` (dead-reckoned over the INS sample's age; None: no prediction).

        Raises RuntimeError before the first INS sample.
        """
        ins = self._ins
        if ins is None:
            raise RuntimeError("no INS sample yet")
        X, Y = self.to_local(ins.lat_deg, ins.lon_deg, ins.height_m)
        psi = yaw_from_azimuth(ins.azimuth_rad)
        r = -ins.azimuth_rate_radps if ins.azimuth_rate_radps is not None else self._r_fd
        age = max(0.0, now_s - ins.t_s) if now_s is not None else 0.0
        if age > 0.0:
            X += ins.vel_east_mps * age
            Y += ins.vel_north_mps * age
            psi += r * age
        if self._last_psi is not None:  # keep yaw continuous across +-pi (turns of any length)
            psi = self.unwrap_yaw(psi, self._last_psi)
        self._last_psi = psi
        vx, vy = body_velocity(ins.vel_north_mps, ins.vel_east_mps, psi)
        return np.array([X, Y, psi, vx, vy, r, *self.wheel_speed_radps], dtype=float)

    def set_initial_yaw(self, psi_rad: float) -> None:
        """Yaw the first estimate is unwrapped towards (the scenario's initial yaw), rad."""
        self._last_psi = psi_rad

    @staticmethod
    def unwrap_yaw(psi_rad: float, reference_rad: float) -> float:
        """psi shifted by a multiple of 2 pi to lie within pi of ``reference_rad``."""
        return reference_rad + math.remainder(psi_rad - reference_rad, 2 * math.pi)
