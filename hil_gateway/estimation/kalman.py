"""Kalman filter state estimator: INS at its measurement time + wheel odometry + torques (docs/estimation.md).

Same public API as ``StateEstimator`` (``on_ins``, ``on_wheel_speed``, ``on_leg_poses``, ``has_ins``,
``state(now_s) -> x (10,)``, ``set_initial_yaw``, ``poses``, ``wheel_speed_radps``) plus ``on_torque``,
``counters``, ``healthy``, ``position_std_m``, ``covariance`` and ``diagnostics()``.

Filter state s (8) = [X, Y, psi, vx, vy, r, b_ax, k_w]: the pose and body velocities of x (paper section
2.1), a longitudinal acceleration bias b_ax (m/s^2: grade, mass and resistance errors of the torque model)
and a wheel scale error k_w (effective rolling radius R (1 + k_w): tyre radius error plus mean slip).
x's wheel speeds w1..w4 are measured directly and handed through.

Process model (an EKF; the choice, docs/estimation.md): a planar rigid body whose longitudinal
acceleration comes from the applied torques through the no-slip sum of eqs 3 and 5,

    (m + 4 J_w / R^2) a_u = sum_i (k_i u_i - T_s(w_i)) cos(delta_i) / R,   w_i = vx / R,

plus random walks on the rest::

    X' = vx cos psi - vy sin psi,  Y' = vx sin psi + vy cos psi,  psi' = r        (kinematics, sec. 2.1)
    vx' = a_u + b_ax + r vy + n_ax      (eq 3 first row; r vy is its Coriolis term)
    vy' = n_ay                          (lateral forces balance the centripetal term r vx, eq 3 row 2)
    r'  = n_r,  b_ax' = n_b,  k_w' = n_k

The full tyre model (eqs 6-8) is not used: its slip dynamics are stiff (0.1 ms time constants,
docs/model.md), and the real robot's tyre is the part of the model we know least.

Measurements, fused with EKF updates:

- wheel speeds (each control instant): the contact velocity along the wheel's rolling direction (the
  contact velocity of eq 4 rotated by delta_i; slip lambda_i of eq 8 folded into k_w and the noise),
  w_i R (1 + k_w) = cos(delta_i)(vx - y_i r) + sin(delta_i)(vy + x_i r), and, when
  the leg poses (steering delta_i, track d) are known, the no-lateral-slip pseudo-measurement
  -sin(delta_i)(vx - y_i r) + cos(delta_i)(vy + x_i r) = 0 (slip angle alpha_i of eq 4 ~ 0: the
  steering follows the path's instantaneous centre, eq 1; this is what makes r and vy observable from
  the wheels alone);
  a wheel whose innovation exceeds ``wheel_gate_sigma`` (a spinning or locked wheel) is left out.
- INS (at ``InsSample.measured_t_s``): X, Y, psi, v_E, v_N, r, chi-square gated on the innovation.

Latency compensation: a bounded history of (time, state, covariance, inputs, wheel measurement) nodes
covers ``history_s``; a delayed INS sample is fused at its measurement time on the node before it and the
later nodes are re-filtered (prediction + their wheel updates) up to the latest control instant.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Any

import numpy as np

from hil_gateway.estimation.estimator import (
    InsSample,
    WheelPoses,
    body_velocity,
    wheel_poses_from_legs,
    yaw_from_azimuth,
)
from hil_gateway.model.params import RobotParams, load_robot_params

STATE_NAMES: tuple[str, ...] = ("X", "Y", "psi", "vx", "vy", "r", "b_ax", "k_w")
N_S = len(STATE_NAMES)
IX, IY, IPSI, IVX, IVY, IR, IB, IK = range(N_S)

# NovAtel OEM enumerations (SPAN-CPT User Manual OM-20000122, "Solution status", "Position or velocity type")
INS_STATUS_SOLUTION_GOOD = 3
POS_TYPE_INS_SBAS, POS_TYPE_INS_PSRSP, POS_TYPE_INS_PSRDIFF = 52, 53, 54
POS_TYPE_INS_RTKFLOAT, POS_TYPE_INS_RTKFIXED = 55, 56

#: Horizontal position 1-sigma of the degraded INS position types, m (INS_RTKFIXED uses
#: ``KalmanConfig.ins_position_std_m``). SPAN-CPT User Manual OM-20000122 Appendix A, table "GNSS
#: performance": single point L1/L2 1.2 m, SBAS 0.6 m, DGPS 0.4 m RMS. RTK float is not in the datasheet:
#: 0.2 m is our assumption (decimetre class).
DEFAULT_POSITION_STD_BY_TYPE_M: Mapping[int, float] = {
    POS_TYPE_INS_RTKFLOAT: 0.20,
    POS_TYPE_INS_PSRDIFF: 0.4,
    POS_TYPE_INS_SBAS: 0.6,
    POS_TYPE_INS_PSRSP: 1.2,
}

_WHEEL_SIGNS = ((1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0))  # W1 FL, W2 RL, W3 FR, W4 RR
_EPS_T = 1e-9


def chi2_quantile(p: float, dof: int) -> float:
    """Chi-square quantile (Wilson-Hilferty; within 2 % of the exact value for dof >= 2, p <= 0.9999)."""
    z = NormalDist().inv_cdf(p)
    h = 2.0 / (9.0 * dof)
    return dof * (1.0 - h + z * math.sqrt(h)) ** 3


@dataclass(frozen=True)
class VehicleConstants:
    """What the process model takes from the robot (robot.toml, docs/model.md), SI.

    Attributes:
        wheelbase_m: l; wheel_radius_m: R; k_motor: k_i (eq 5, wheel torque per motor torque).
        mass_eff_kg: m + 4 J_w / R^2, the translational mass with the wheels' inertia (eqs 3 + 5).
        viscous_nms, coulomb_nm, coulomb_smoothing_radps: T_s(w) = b w + T_c tanh(w / w_c) (eq 5).
    """

    wheelbase_m: float
    wheel_radius_m: float
    k_motor: float
    mass_eff_kg: float
    viscous_nms: float
    coulomb_nm: float
    coulomb_smoothing_radps: float

    @classmethod
    def from_params(cls, params: RobotParams) -> VehicleConstants:
        r = params.wheel_radius_m
        return cls(
            wheelbase_m=params.wheelbase_m,
            wheel_radius_m=r,
            k_motor=params.k_motor,
            mass_eff_kg=params.mass_kg + 4.0 * params.wheel_inertia_kgm2 / r**2,
            viscous_nms=params.viscous_nms,
            coulomb_nm=params.coulomb_nm,
            coulomb_smoothing_radps=params.coulomb_smoothing_radps,
        )


@dataclass(frozen=True)
class KalmanConfig:
    """Noise figures, gates, history and health bounds of ``KalmanEstimator`` (1-sigma, SI).

    INS (NovAtel SPAN-CPT; RTK figures as quoted from its datasheet in issue 9, the rest from the SPAN-CPT
    User Manual OM-20000122 Appendix A):
        ins_position_std_m: horizontal position with RTK fixed (or no position type given), 1 cm RMS.
            Degraded types: ``position_std_by_type_m``; any other type is rejected
            (``ins_bad_position_type``).
        ins_velocity_std_mps: 0.02-0.03 m/s RMS; the upper figure (the filter should not over-trust it).
        ins_heading_std_rad: 0.05 deg RMS (datasheet, with RTK).
        ins_yaw_rate_std_radps: azimuth rate. The KVH FOG: angular random walk 0.0667 deg/sqrt(h) (1.9e-4
            rad/s at 100 Hz), in-run bias 1 deg/h; 0.002 rad/s (10x) covers vibration and the level-frame
            vs body-frame difference on a grade.
        accepted_ins_status: INS status values fused (3 = INS_SOLUTION_GOOD); others: ``ins_bad_status``.
        assumed_ins_latency_s: measurement time = arrival - this when ``measured_t_s`` is None (0: the
            arrival time, as ``StateEstimator``; the datasheet latency is 20 ms).
    Wheels:
        wheel_speed_std_radps: encoder velocity noise + quantisation (0.05 rad/s = 5 mm/s at the rim).
        wheel_slip_std_frac: random slip, fraction of the wheel speed (the mean is k_w): 0.5 %; a
            Burckhardt tyre (dry asphalt, slope c1 c2 = 30.7) slips 0.3 % per 1 m/s^2 of acceleration.
        lateral_slip_std_mps: no-lateral-slip pseudo-measurement (slip angles, steering errors): 0.05 m/s.
        wheel_gate_sigma: a wheel whose normalised innovation exceeds this is not used (``wheel_gated``).
    Process noise (power spectral densities of the random walks above):
        position_psd_m2ps, heading_psd_rad2ps: unmodelled drift of the pose (1 mm/sqrt(s); 0.1 deg/sqrt(s),
            the differential slip a 4-wheel odometry accumulates in heading).
        accel_x_psd, accel_y_psd: m^2/s^3 (torque ripple and lag, tyre and grade effects not in a_u).
        yaw_accel_psd: rad^2/s^3 (entering a 3 m arc at 1 m/s, r rises 0.33 rad/s within ~0.5 s: 0.013
            rad/s per 20 ms step, (0.013)^2 / 0.02 s = 0.009).
        accel_bias_psd: m^2/s^5; wheel_scale_psd: 1/s (tyre wear, load, surface).
        initial_accel_bias_std_mps2, initial_wheel_scale_std: prior (1 % radius).
        max_accel_mps2: |a_u| bound (traction: mu_peak g = 11.5 m/s^2 on dry asphalt; 8 leaves margin).
    Gating and re-initialisation:
        ins_gate_probability: chi-square gate on the INS innovation (NIS) at this probability.
        reinit_after_rejections: after this many consecutive gated INS samples the filter re-initialises
            from the INS (``ins_reinit``): a real re-fix is accepted 0.5 s (50 Hz) after it happened.
    History (latency compensation): history_s (> the largest INS latency), max_history_nodes (hard bound),
        max_predict_step_s (prediction sub-step).
    Health (supervisor's safe stop): max_position_std_m (largest horizontal 1-sigma), max_yaw_std_rad.
        nis_window: samples of the running mean NIS in ``diagnostics()``.
    """

    ins_position_std_m: float = 0.01
    ins_velocity_std_mps: float = 0.03
    ins_heading_std_rad: float = math.radians(0.05)
    ins_yaw_rate_std_radps: float = 0.002
    position_std_by_type_m: Mapping[int, float] = field(
        default_factory=lambda: dict(DEFAULT_POSITION_STD_BY_TYPE_M)
    )
    accepted_ins_status: tuple[int, ...] = (INS_STATUS_SOLUTION_GOOD,)
    assumed_ins_latency_s: float = 0.0
    wheel_speed_std_radps: float = 0.05
    wheel_slip_std_frac: float = 0.005
    lateral_slip_std_mps: float = 0.05
    wheel_gate_sigma: float = 5.0
    position_psd_m2ps: float = 1e-6
    heading_psd_rad2ps: float = 3e-6
    accel_x_psd: float = 0.05
    accel_y_psd: float = 0.01
    yaw_accel_psd: float = 0.01
    accel_bias_psd: float = 0.01
    wheel_scale_psd: float = 1e-7
    initial_accel_bias_std_mps2: float = 0.5
    initial_wheel_scale_std: float = 0.01
    max_accel_mps2: float = 8.0
    ins_gate_probability: float = 0.999
    reinit_after_rejections: int = 25
    history_s: float = 0.5
    max_history_nodes: int = 128
    max_predict_step_s: float = 0.02
    max_position_std_m: float = 0.05
    max_yaw_std_rad: float = math.radians(1.0)
    nis_window: int = 250

    def __post_init__(self) -> None:
        positive = (
            "ins_position_std_m",
            "ins_velocity_std_mps",
            "ins_heading_std_rad",
            "ins_yaw_rate_std_radps",
            "wheel_speed_std_radps",
            "lateral_slip_std_mps",
            "wheel_gate_sigma",
            "max_accel_mps2",
            "history_s",
            "max_predict_step_s",
            "max_position_std_m",
            "max_yaw_std_rad",
        )
        non_negative = (
            "assumed_ins_latency_s",
            "wheel_slip_std_frac",
            "position_psd_m2ps",
            "heading_psd_rad2ps",
            "accel_x_psd",
            "accel_y_psd",
            "yaw_accel_psd",
            "accel_bias_psd",
            "wheel_scale_psd",
            "initial_accel_bias_std_mps2",
            "initial_wheel_scale_std",
        )
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"KalmanConfig.{name} must be > 0, got {v}")
        for name in non_negative:
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"KalmanConfig.{name} must be >= 0, got {v}")
        if not 0.5 < self.ins_gate_probability < 1.0:
            raise ValueError(
                f"KalmanConfig.ins_gate_probability must be in (0.5, 1), got {self.ins_gate_probability}"
            )
        if self.reinit_after_rejections < 1 or self.max_history_nodes < 2 or self.nis_window < 1:
            raise ValueError(
                "KalmanConfig: reinit_after_rejections >= 1, max_history_nodes >= 2, nis_window >= 1"
            )
        for t, sd in self.position_std_by_type_m.items():
            if not (math.isfinite(sd) and sd > 0):
                raise ValueError(f"KalmanConfig.position_std_by_type_m[{t}] must be > 0, got {sd}")


class _Node:
    """One history entry: the posterior at t after this node's wheel update, and the inputs held from t."""

    __slots__ = ("t", "s", "P", "u", "steer", "track", "lateral", "wheels")

    def __init__(self, t, s, P, u, steer, track, lateral, wheels=None) -> None:
        self.t: float = t
        self.s: np.ndarray = s
        self.P: np.ndarray = P
        self.u: np.ndarray = u
        self.steer: np.ndarray = steer
        self.track: float = track
        self.lateral: bool = lateral
        self.wheels: np.ndarray | None = wheels  # (4,) rad/s, NaN where no fresh reading


class KalmanEstimator:
    """EKF state estimator with latency compensation, gating, dropout handling (module docstring).

    Args:
        to_local: (lat_deg, lon_deg, height_m) -> (X east m, Y north m) in the scenario's local frame.
        nominal_track_m: d0, m (the track until the leg poses are known).
        config: noise figures etc. (``KalmanConfig()``: SPAN-CPT + BITNAZA drives).
        vehicle: process-model constants (None: from the shipped robot.toml).

    Bad input (non-finite values, bad INS status, outliers) is counted in ``counters`` per reason and
    never raises; ``state`` raises RuntimeError only before the first INS sample (as ``StateEstimator``).
    """

    def __init__(
        self,
        to_local: Callable[[float, float, float], tuple[float, float]],
        nominal_track_m: float,
        config: KalmanConfig | None = None,
        vehicle: VehicleConstants | None = None,
    ) -> None:
        self.to_local = to_local
        self.nominal_track_m = float(nominal_track_m)
        self.config = config if config is not None else KalmanConfig()
        self.vehicle = vehicle if vehicle is not None else VehicleConstants.from_params(load_robot_params())
        self.wheel_speed_radps = np.zeros(4)
        self.poses: WheelPoses | None = None
        self.counters: dict[str, int] = {}
        c = self.config
        self._nodes: list[_Node] = []
        self._u = np.zeros(4)
        self._fresh = np.zeros(4, dtype=bool)
        self._yaw_ref: float | None = None
        self._last_ins_t = -math.inf
        self._consecutive_gated = 0
        self._n_ins_fused = 0
        self._last_innovation: np.ndarray | None = None
        self._last_nis = math.nan
        self._nis: list[float] = []
        self._gate = {m: chi2_quantile(c.ins_gate_probability, m) for m in (5, 6)}
        self._q = np.array(
            [
                c.position_psd_m2ps,
                c.position_psd_m2ps,
                c.heading_psd_rad2ps,
                c.accel_x_psd,
                c.accel_y_psd,
                c.yaw_accel_psd,
                c.accel_bias_psd,
                c.wheel_scale_psd,
            ]
        )
        self._eye = np.eye(N_S)
        half_l = 0.5 * self.vehicle.wheelbase_m
        self._wx = np.array([sx * half_l for sx, _ in _WHEEL_SIGNS])  # x_i, m
        self._wy_sign = np.array([sy for _, sy in _WHEEL_SIGNS])  # y_i = sign d / 2

    # ---- inputs ---------------------------------------------------------------------------------------
    def _count(self, reason: str) -> None:
        self.counters[reason] = self.counters.get(reason, 0) + 1

    def on_wheel_speed(self, wheel_index: int, speed_radps: float) -> None:
        """Wheel i (0..3 for W1..W4) angular speed, rad/s; fused at the next control instant."""
        if not (0 <= wheel_index < 4):
            self._count("wheel_index_invalid")
            return
        if not math.isfinite(speed_radps):
            self._count("wheel_invalid")
            return
        self.wheel_speed_radps[wheel_index] = speed_radps
        self._fresh[wheel_index] = True

    def on_leg_poses(self, lateral_m, height_m, yaw_rad) -> None:
        """The four leg poses (lateral, height, yaw = steering delta_i), as ``StateEstimator``."""
        poses = wheel_poses_from_legs(lateral_m, height_m, yaw_rad, self.nominal_track_m)
        if not (
            np.all(np.isfinite(poses.steering_rad)) and math.isfinite(poses.track_m) and poses.track_m > 0
        ):
            self._count("poses_invalid")
            return
        self.poses = poses

    def on_torque(self, u_nm: Any, t_s: float) -> None:
        """Motor torques u (4,), N m at the motor shaft, applied from ``t_s`` on (the prediction's input)."""
        u = np.asarray(u_nm, dtype=float).reshape(-1)
        if u.shape != (4,) or not np.all(np.isfinite(u)) or not math.isfinite(t_s):
            self._count("torque_invalid")
            return
        self._u = u.copy()
        if self._nodes:
            self._advance(t_s, apply_wheels=True)
            self._nodes[-1].u = self._u

    def set_initial_yaw(self, psi_rad: float) -> None:
        """Yaw the first estimate is unwrapped towards (the scenario's initial yaw), rad."""
        self._yaw_ref = float(psi_rad)

    @staticmethod
    def unwrap_yaw(psi_rad: float, reference_rad: float) -> float:
        """psi shifted by a multiple of 2 pi to lie within pi of ``reference_rad``."""
        return reference_rad + math.remainder(psi_rad - reference_rad, 2 * math.pi)

    # ---- INS ------------------------------------------------------------------------------------------
    def accepts_ins(self, sample: InsSample) -> bool:
        """The sample's INS status and position type are ones the filter fuses (nothing counted)."""
        c = self.config
        if sample.ins_status is not None and sample.ins_status not in c.accepted_ins_status:
            return False
        t = sample.position_type
        return t is None or t == POS_TYPE_INS_RTKFIXED or t in c.position_std_by_type_m

    def _ins_measurement(self, sample: InsSample) -> tuple[float, np.ndarray, np.ndarray] | None:
        """(measurement time, z, measurement variances) of a sample, or None (counted) if it is unusable."""
        c = self.config
        if sample.ins_status is not None and sample.ins_status not in c.accepted_ins_status:
            self._count("ins_bad_status")
            return None
        pos_std = c.ins_position_std_m
        if sample.position_type is not None and sample.position_type != POS_TYPE_INS_RTKFIXED:
            if sample.position_type not in c.position_std_by_type_m:
                self._count("ins_bad_position_type")
                return None
            pos_std = c.position_std_by_type_m[sample.position_type]
        vals = (
            sample.t_s,
            sample.lat_deg,
            sample.lon_deg,
            sample.height_m,
            sample.vel_north_mps,
            sample.vel_east_mps,
            sample.azimuth_rad,
        )
        if not all(math.isfinite(v) for v in vals):
            self._count("ins_invalid")
            return None
        if sample.measured_t_s is None:
            t_m = sample.t_s - c.assumed_ins_latency_s
        elif not math.isfinite(sample.measured_t_s):
            self._count("ins_invalid")
            return None
        elif sample.measured_t_s > sample.t_s + 1e-3:  # measured after it arrived: the clock map is wrong
            self._count("ins_time_future")
            t_m = sample.t_s
        else:
            t_m = sample.measured_t_s
        try:
            x_m, y_m = self.to_local(sample.lat_deg, sample.lon_deg, sample.height_m)
        except (ValueError, ArithmeticError):
            self._count("ins_invalid")
            return None
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            self._count("ins_invalid")
            return None
        rate = sample.azimuth_rate_radps
        has_rate = rate is not None and math.isfinite(rate)
        m = 6 if has_rate else 5
        z = np.empty(m)
        z[:5] = (x_m, y_m, yaw_from_azimuth(sample.azimuth_rad), sample.vel_east_mps, sample.vel_north_mps)
        r_var = np.empty(m)
        r_var[:5] = (
            pos_std**2,
            pos_std**2,
            c.ins_heading_std_rad**2,
            c.ins_velocity_std_mps**2,
            c.ins_velocity_std_mps**2,
        )
        if has_rate:
            z[5] = -float(rate)  # azimuth rate is clockwise
            r_var[5] = c.ins_yaw_rate_std_radps**2
        return t_m, z, r_var

    def on_ins(self, sample: InsSample) -> None:
        """Fuse one INS solution at its measurement time (module docstring: latency compensation)."""
        meas = self._ins_measurement(sample)
        if meas is None:
            return
        t_m, z, r_var = meas
        if not self._nodes:
            self._initialise(t_m, z, r_var, self._yaw_ref)
            self._last_ins_t = t_m
            return
        if t_m <= self._last_ins_t + _EPS_T:
            self._count("ins_out_of_order")
            return
        if t_m > self._nodes[-1].t:
            self._advance(t_m, apply_wheels=False)
        idx = self._base_index(t_m)
        if idx is None:
            self._count("ins_too_old")
            return
        self._last_ins_t = t_m
        base = self._nodes[idx]
        s, P = self._propagate(base.s, base.P, t_m - base.t, base.u, base.steer)
        ok, s, P, nu, nis = self._ins_update(s, P, z, r_var)
        self._last_innovation = nu
        self._last_nis = nis
        if not ok:
            self._count("ins_gated")
            self._consecutive_gated += 1
            if self._consecutive_gated >= self.config.reinit_after_rejections:
                self._count("ins_reinit")
                self._consecutive_gated = 0
                self._reinitialise(idx, t_m, z, r_var)
            return
        self._consecutive_gated = 0
        self._n_ins_fused += 1
        self._nis.append(nis)
        if len(self._nis) > self.config.nis_window:
            del self._nis[0]
        if t_m > base.t + _EPS_T:
            self._nodes.insert(idx + 1, _Node(t_m, s, P, base.u, base.steer, base.track, base.lateral))
            idx += 1
        else:
            base.s, base.P = s, P
        self._replay(idx)

    def _base_index(self, t: float) -> int | None:
        """Index of the latest history node at or before t (None if t is older than the history)."""
        for i in range(len(self._nodes) - 1, -1, -1):
            if self._nodes[i].t <= t + _EPS_T:
                return i
        return None

    def _initial_state(self, z: np.ndarray, r_var: np.ndarray, yaw_ref: float | None):
        c = self.config
        psi = float(z[2]) if yaw_ref is None else self.unwrap_yaw(float(z[2]), yaw_ref)
        vx, vy = body_velocity(float(z[4]), float(z[3]), psi)
        has_rate = z.shape[0] == 6
        s = np.array([z[0], z[1], psi, vx, vy, z[5] if has_rate else 0.0, 0.0, 0.0])
        P = np.diag(
            [
                r_var[0],
                r_var[1],
                r_var[2],
                r_var[3],
                r_var[3],
                r_var[5] if has_rate else 0.5**2,
                c.initial_accel_bias_std_mps2**2,
                c.initial_wheel_scale_std**2,
            ]
        )
        return s, P

    def _steer_track(self) -> tuple[np.ndarray, float, bool]:
        p = self.poses
        if p is None:
            return np.zeros(4), self.nominal_track_m, False
        return p.steering_rad.copy(), p.track_m, True

    def _initialise(self, t_m: float, z: np.ndarray, r_var: np.ndarray, yaw_ref: float | None) -> None:
        s, P = self._initial_state(z, r_var, yaw_ref)
        steer, track, lateral = self._steer_track()
        self._nodes = [_Node(t_m, s, P, self._u.copy(), steer, track, lateral)]

    def _reinitialise(self, idx: int, t_m: float, z: np.ndarray, r_var: np.ndarray) -> None:
        """Restart from the INS at t_m (after repeated rejections) and re-filter the later nodes."""
        base = self._nodes[idx]
        s, P = self._initial_state(z, r_var, float(base.s[IPSI]))
        node = _Node(t_m, s, P, base.u, base.steer, base.track, base.lateral)
        later = [n for n in self._nodes[idx + 1 :] if n.t > t_m + _EPS_T]
        self._nodes = [node, *later]
        self._nis.clear()
        self._replay(0)

    # ---- filter core ----------------------------------------------------------------------------------
    def _accel_from_torque(self, u: np.ndarray, steer: np.ndarray, vx: float) -> tuple[float, float]:
        """(a_u, d a_u / d vx): the no-slip longitudinal acceleration of eqs 3 + 5 (module docstring)."""
        v = self.vehicle
        w = vx / v.wheel_radius_m
        th = math.tanh(w / v.coulomb_smoothing_radps)
        ts = v.viscous_nms * w + v.coulomb_nm * th
        dts_dw = v.viscous_nms + v.coulomb_nm / v.coulomb_smoothing_radps * (1.0 - th * th)
        cos_d = np.cos(steer)
        sum_c = float(cos_d.sum())
        denom = v.wheel_radius_m * v.mass_eff_kg
        a = (v.k_motor * float(u @ cos_d) - ts * sum_c) / denom
        lim = self.config.max_accel_mps2
        if abs(a) >= lim:
            return math.copysign(lim, a), 0.0
        return a, -dts_dw * sum_c / (denom * v.wheel_radius_m)

    def _propagate(
        self, s: np.ndarray, P: np.ndarray, dt_total: float, u: np.ndarray, steer: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """EKF prediction over dt_total (sub-steps <= max_predict_step_s); new arrays, inputs untouched."""
        if dt_total <= _EPS_T:
            return s.copy(), P.copy()
        n = max(1, math.ceil(dt_total / self.config.max_predict_step_s - 1e-9))
        dt = dt_total / n
        s = s.copy()
        F = self._eye.copy()
        qd = self._q * dt
        for _ in range(n):
            psi, vx, vy, r, b = s[IPSI], s[IVX], s[IVY], s[IR], s[IB]
            pm = psi + 0.5 * r * dt
            c, sn = math.cos(pm), math.sin(pm)
            ve, vn = vx * c - vy * sn, vx * sn + vy * c
            a, da = self._accel_from_torque(u, steer, vx)
            s[IX] += dt * ve
            s[IY] += dt * vn
            s[IPSI] += dt * r
            s[IVX] += dt * (a + b + r * vy)
            F[IX, IPSI], F[IX, IVX], F[IX, IVY], F[IX, IR] = -dt * vn, dt * c, -dt * sn, -0.5 * dt * dt * vn
            F[IY, IPSI], F[IY, IVX], F[IY, IVY], F[IY, IR] = dt * ve, dt * sn, dt * c, 0.5 * dt * dt * ve
            F[IPSI, IR] = dt
            F[IVX, IVX], F[IVX, IVY], F[IVX, IR], F[IVX, IB] = 1.0 + dt * da, dt * r, dt * vy, dt
            P = F @ P @ F.T
            P.flat[:: N_S + 1] += qd
        return s, P

    def _update(
        self, s: np.ndarray, P: np.ndarray, cols: np.ndarray, H: np.ndarray, nu: np.ndarray, S: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Kalman update; H (m, len(cols)) acts on the states ``cols`` only, S its innovation covariance.

        P - K S K^T with the optimal gain K = P H^T S^-1 (equal to the Joseph form for it), symmetrised.
        """
        pht = P[:, cols] @ H.T  # (n, m)
        K = np.linalg.solve(S, pht.T).T
        s = s + K @ nu
        P = P - K @ pht.T
        return s, 0.5 * (P + P.T)

    _WHEEL_COLS = np.array([IVX, IVY, IR, IK])
    _INS_COLS = np.array([IX, IY, IPSI, IVX, IVY, IR])
    _WHEEL_IX = np.ix_(_WHEEL_COLS, _WHEEL_COLS)
    _INS_IX = np.ix_(_INS_COLS, _INS_COLS)

    def _wheel_update(
        self,
        s: np.ndarray,
        P: np.ndarray,
        wheels: np.ndarray,
        steer: np.ndarray,
        track: float,
        lateral: bool,
        count: bool,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Fuse the wheel speeds (NaN: none) and the no-lateral-slip constraints (module docstring)."""
        c = self.config
        vx, vy, r, k = s[IVX], s[IVY], s[IR], s[IK]
        scale = 1.0 / (self.vehicle.wheel_radius_m * (1.0 + k))
        cd, sd = np.cos(steer), np.sin(steer)
        xi, yi = self._wx, self._wy_sign * (0.5 * track)
        vix, viy = vx - yi * r, vy + xi * r
        vwx = cd * vix + sd * viy
        n_rows = 8 if lateral else 4
        H = np.zeros((n_rows, 4))  # columns vx, vy, r, k_w
        nu = np.empty(n_rows)
        r_var = np.empty(n_rows)
        # longitudinal rows 0..3: w_i = v_wx_i / (R (1 + k_w))
        H[:4, 0], H[:4, 1], H[:4, 2], H[:4, 3] = (
            cd * scale,
            sd * scale,
            (xi * sd - yi * cd) * scale,
            -vwx * scale / (1.0 + k),
        )
        nu[:4] = wheels - vwx * scale
        r_var[:4] = c.wheel_speed_std_radps**2 + (c.wheel_slip_std_frac * wheels) ** 2
        if lateral:  # rows 4..7: v_wy_i = -sin(delta_i) v_ix + cos(delta_i) v_iy = 0
            H[4:, 0], H[4:, 1], H[4:, 2] = -sd, cd, sd * yi + cd * xi
            nu[4:] = sd * vix - cd * viy
            r_var[4:] = c.lateral_slip_std_mps**2
        use = np.isfinite(nu)
        if not use.any():
            return s, P
        cols = self._WHEEL_COLS
        Pc = P[self._WHEEL_IX]
        HPc = H @ Pc
        s_ii = (HPc * H).sum(axis=1) + r_var
        with np.errstate(invalid="ignore"):
            gated = use & (nu * nu > c.wheel_gate_sigma**2 * s_ii)
        if count and gated.any():
            n_long, n_lat = int(gated[:4].sum()), int(gated[4:].sum())
            if n_long:
                self.counters["wheel_gated"] = self.counters.get("wheel_gated", 0) + n_long
            if n_lat:
                self.counters["lateral_gated"] = self.counters.get("lateral_gated", 0) + n_lat
        use &= ~gated
        if not use.all():
            if not use.any():
                return s, P
            H, nu, r_var = H[use], nu[use], r_var[use]
            HPc = HPc[use]
        S = HPc @ H.T
        S.flat[:: S.shape[0] + 1] += r_var
        return self._update(s, P, cols, H, nu, S)

    def _ins_update(
        self, s: np.ndarray, P: np.ndarray, z: np.ndarray, r_var: np.ndarray
    ) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray, float]:
        """(accepted, s, P, innovation, NIS) of one INS measurement; rejected when NIS > the chi2 gate."""
        m = z.shape[0]
        psi, vx, vy = s[IPSI], s[IVX], s[IVY]
        c, sn = math.cos(psi), math.sin(psi)
        ve, vn = vx * c - vy * sn, vx * sn + vy * c
        H = np.zeros((m, 6))  # columns X, Y, psi, vx, vy, r
        H[0, 0] = H[1, 1] = H[2, 2] = 1.0
        H[3, 2], H[3, 3], H[3, 4] = -vn, c, -sn
        H[4, 2], H[4, 3], H[4, 4] = ve, sn, c
        nu = np.empty(m)
        nu[:5] = (z[0] - s[IX], z[1] - s[IY], math.remainder(z[2] - psi, 2 * math.pi), z[3] - ve, z[4] - vn)
        if m == 6:
            H[5, 5] = 1.0
            nu[5] = z[5] - s[IR]
        cols = self._INS_COLS
        S = H @ P[self._INS_IX] @ H.T
        S.flat[:: m + 1] += r_var
        try:
            nis = float(nu @ np.linalg.solve(S, nu))
        except np.linalg.LinAlgError:
            return False, s, P, nu, math.inf
        if not (math.isfinite(nis) and nis <= self._gate[m]):
            return False, s, P, nu, nis
        s, P = self._update(s, P, cols, H, nu, S)
        return True, s, P, nu, nis

    def _advance(self, t: float, apply_wheels: bool) -> None:
        """Predict the latest node to t (a new node) and, if asked, fuse the fresh wheel speeds there."""
        nodes = self._nodes
        last = nodes[-1]
        if t > last.t + _EPS_T:
            s, P = self._propagate(last.s, last.P, t - last.t, last.u, last.steer)
            steer, track, lateral = self._steer_track()
            nodes.append(_Node(t, s, P, self._u.copy(), steer, track, lateral))
            self._prune()
        elif t < last.t - _EPS_T:
            return  # never predict backwards; fresh wheel speeds wait for the next instant
        if apply_wheels and self._fresh.any():
            node = nodes[-1]
            w = np.where(self._fresh, self.wheel_speed_radps, np.nan)
            node.s, node.P = self._wheel_update(node.s, node.P, w, node.steer, node.track, node.lateral, True)
            node.wheels = w if node.wheels is None else np.where(np.isfinite(w), w, node.wheels)
            self._fresh[:] = False

    def _replay(self, idx: int) -> None:
        """Re-filter the nodes after ``idx`` from its (updated) posterior: predictions + wheel updates."""
        nodes = self._nodes
        prev = nodes[idx]
        s, P = prev.s, prev.P
        for j in range(idx + 1, len(nodes)):
            nd = nodes[j]
            s, P = self._propagate(s, P, nd.t - prev.t, prev.u, prev.steer)
            if nd.wheels is not None:
                s, P = self._wheel_update(s, P, nd.wheels, nd.steer, nd.track, nd.lateral, False)
            nd.s, nd.P = s, P
            prev = nd

    def _prune(self) -> None:
        nodes = self._nodes
        horizon = nodes[-1].t - self.config.history_s
        n_drop = 0
        while len(nodes) - n_drop > 1 and (
            nodes[n_drop + 1].t <= horizon or len(nodes) - n_drop > self.config.max_history_nodes
        ):
            n_drop += 1
        if n_drop:
            del nodes[:n_drop]

    # ---- outputs --------------------------------------------------------------------------------------
    @property
    def has_ins(self) -> bool:
        """True once an INS sample has initialised the filter."""
        return bool(self._nodes)

    def state(self, now_s: float | None = None) -> np.ndarray:
        """x (10,) = [X, Y, psi, vx, vy, r, w1..w4] at the control instant ``now_s``.

        Advances the filter to now_s (prediction with the held torques) and fuses the wheel speeds
        received since the last instant; None: the latest estimate, no prediction. The wheel speeds
        are the measured ones. Raises RuntimeError before the first INS sample.
        """
        if not self._nodes:
            raise RuntimeError("no INS sample yet")
        if now_s is not None:
            if math.isfinite(now_s):
                self._advance(float(now_s), apply_wheels=True)
            else:
                self._count("time_invalid")
        s = self._nodes[-1].s
        return np.array([*s[:6], *self.wheel_speed_radps], dtype=float)

    @property
    def filter_state(self) -> np.ndarray:
        """s (8,) at ``time_s`` (``STATE_NAMES``)."""
        return self._nodes[-1].s.copy() if self._nodes else np.full(N_S, np.nan)

    @property
    def time_s(self) -> float:
        """Time of the latest estimate (the last control instant or INS measurement), s."""
        return self._nodes[-1].t if self._nodes else math.nan

    @property
    def covariance(self) -> np.ndarray:
        """P (8, 8) of the latest estimate (``STATE_NAMES`` order); NaN before the first INS sample."""
        return self._nodes[-1].P.copy() if self._nodes else np.full((N_S, N_S), np.nan)

    @property
    def position_std_m(self) -> float:
        """Largest horizontal 1-sigma, m (sqrt of P_XY's largest eigenvalue), inf before INS."""
        if not self._nodes:
            return math.inf
        P = self._nodes[-1].P
        a, b, d = P[IX, IX], P[IX, IY], P[IY, IY]
        lam = 0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b)
        return math.sqrt(lam) if math.isfinite(lam) and lam >= 0 else math.inf

    @property
    def yaw_std_rad(self) -> float:
        """1-sigma yaw error, rad; inf before INS."""
        if not self._nodes:
            return math.inf
        v = self._nodes[-1].P[IPSI, IPSI]
        return math.sqrt(v) if math.isfinite(v) and v >= 0 else math.inf

    @property
    def healthy(self) -> bool:
        """False before the first INS sample or while the position or yaw 1-sigma exceeds its bound
        (``max_position_std_m``, ``max_yaw_std_rad``): the supervisor's cue for a safe stop."""
        c = self.config
        return (
            self.has_ins
            and self.position_std_m <= c.max_position_std_m
            and self.yaw_std_rad <= c.max_yaw_std_rad
        )

    @property
    def history_len(self) -> int:
        """Number of history nodes (bounded by ``history_s`` and ``max_history_nodes``)."""
        return len(self._nodes)

    def diagnostics(self) -> dict[str, Any]:
        """For logging: time, state and std per state name, health, last INS innovation (z - h, order X, Y,
        psi, v_E, v_N[, r]) and NIS, running mean NIS, age of the last INS measurement, counters."""
        s = self.filter_state
        P = self.covariance
        std = np.sqrt(np.clip(np.diag(P), 0.0, None)) if self._nodes else np.full(N_S, np.nan)
        nu = self._last_innovation
        return {
            "t_s": self.time_s,
            "state": {n: float(v) for n, v in zip(STATE_NAMES, s, strict=True)},
            "std": {n: float(v) for n, v in zip(STATE_NAMES, std, strict=True)},
            "position_std_m": self.position_std_m,
            "yaw_std_rad": self.yaw_std_rad,
            "healthy": self.healthy,
            "ins_innovation": None if nu is None else [float(v) for v in nu],
            "ins_nis": self._last_nis,
            "ins_nis_mean": float(np.mean(self._nis)) if self._nis else math.nan,
            "ins_fused": self._n_ins_fused,
            "ins_age_s": self.time_s - self._last_ins_t if self._nodes else math.nan,
            "ins_consecutive_gated": self._consecutive_gated,
            "history_len": len(self._nodes),
            "counters": dict(self.counters),
        }
