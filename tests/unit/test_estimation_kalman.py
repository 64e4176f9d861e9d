"""Kalman state estimator against a small truth simulator: accuracy, latency compensation, gating, dropout.

The truth: the robot drives a line and a ~95 deg arc of radius 3 m with symmetric 4-wheel (Ackermann,
eq 1) steering, accelerating to 1 m/s. The sensors, as the gateway sees them at its 50 Hz control
instants: wheel speeds with a 0.4 % tyre radius error, acceleration slip, random slip and encoder noise;
steering angles with a small per-leg bias; applied torques from a plant 5 % heavier than the model; INS
at 50 Hz with SPAN-CPT white noise (1 cm, 0.02 m/s, 0.05 deg, 0.002 rad/s), delayed by a latency plus
jitter and stamped by the gateway with the control instant it was read at.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from hil_gateway.estimation.estimator import InsSample, StateEstimator
from hil_gateway.estimation.gnss_clock import SECONDS_PER_WEEK, GnssClock
from hil_gateway.estimation.kalman import (
    N_S,
    KalmanConfig,
    KalmanEstimator,
    VehicleConstants,
    chi2_quantile,
)
from hil_gateway.model.params import load_robot_params

R_EARTH = 6378137.0
PARAMS = load_robot_params()
VEHICLE = VehicleConstants.from_params(PARAMS)
D0 = PARAMS.track_nominal_m
HALF_L = 0.5 * PARAMS.wheelbase_m
WHEEL_XY = [(HALF_L, 0.5 * D0), (-HALF_L, 0.5 * D0), (HALF_L, -0.5 * D0), (-HALF_L, -0.5 * D0)]
GPS_SOW0 = 345600.0  # seconds of week at sim time 0


def to_local(lat_deg, lon_deg, h):
    """Equirectangular local frame around (0, 0): exact inverse of ``to_geo``."""
    return math.radians(lon_deg) * R_EARTH, math.radians(lat_deg) * R_EARTH


def to_geo(x_m, y_m):
    return math.degrees(y_m / R_EARTH), math.degrees(x_m / R_EARTH)


def curvature(s_m: float) -> float:
    """Path curvature at arc length s: 4 m line, 0.5 m ramp in, arc of radius 3 m, 0.5 m ramp out, line."""
    k = 1.0 / 3.0
    if s_m < 4.0:
        return 0.0
    if s_m < 4.5:
        return k * (s_m - 4.0) / 0.5
    if s_m < 9.0:
        return k
    if s_m < 9.5:
        return k * (9.5 - s_m) / 0.5
    return 0.0


@dataclass
class Sim:
    """Truth + sensors; ``run`` drives one or more estimators and returns the errors at each instant."""

    duration_s: float = 14.0
    latency_s: float = 0.02
    jitter_s: float = 0.004
    seed: int = 1
    pos_noise_m: float = 0.01
    vel_noise_mps: float = 0.02
    yaw_noise_rad: float = math.radians(0.05)
    rate_noise_radps: float = 0.002
    wheel_noise_radps: float = 0.02
    radius_error: float = 0.004
    slip_noise: float = 0.002
    jump_at_s: float | None = None  # one INS frame measured at/after this time is 100 m off in X
    offset_from_s: float | None = None  # from this time on, the INS is 3 m off in Y (a re-fix elsewhere)
    dropout: tuple[float, float] | None = None  # INS measured in [t0, t1) is never delivered
    bad_status: tuple[float, float] | None = None  # INS measured in [t0, t1) reports INS_ALIGNING (1)
    stamp_measured: bool = True  # fill measured_t_s (through a GnssClock)
    dt_s: float = 0.001
    ctrl_period_s: float = 0.02
    ins_period_s: float = 0.02
    ins_phase_s: float = 0.007
    truth: dict = field(default_factory=dict)
    n_delivered: int = 0

    def simulate_truth(self) -> None:
        """Integrate the truth at dt_s: speed ramp 0.5 m/s^2 to 1 m/s, the path's curvature, vy = 0."""
        n = int(round(self.duration_s / self.dt_s)) + 1
        t = np.arange(n) * self.dt_s
        v = np.minimum(0.5 * t, 1.0)
        a = np.where(t < 2.0, 0.5, 0.0)
        X, Y, psi, s = (np.zeros(n) for _ in range(4))
        r = np.zeros(n)
        for i in range(n - 1):
            r[i] = v[i] * curvature(s[i])
            pm = psi[i] + 0.5 * r[i] * self.dt_s
            X[i + 1] = X[i] + self.dt_s * v[i] * math.cos(pm)
            Y[i + 1] = Y[i] + self.dt_s * v[i] * math.sin(pm)
            psi[i + 1] = psi[i] + self.dt_s * r[i]
            s[i + 1] = s[i] + self.dt_s * v[i]
        r[-1] = v[-1] * curvature(s[-1])
        k = np.array([curvature(si) for si in s])
        self.truth = {"t": t, "X": X, "Y": Y, "psi": psi, "vx": v, "vy": np.zeros(n), "r": r, "a": a, "k": k}

    def at(self, t_s: float) -> int:
        return int(round(t_s / self.dt_s))

    def run(self, estimators: dict[str, object]) -> dict[str, dict[str, np.ndarray]]:
        if not self.truth:
            self.simulate_truth()
        T = self.truth
        rng = np.random.default_rng(self.seed)
        steer_bias = rng.normal(0.0, 0.003, 4)
        clock = GnssClock(latency_floor_s=self.latency_s)
        # INS samples: (arrival_s, InsSample fields without t_s)
        pending: list[tuple[float, dict]] = []
        t_meas = self.ins_phase_s
        jumped = False
        while t_meas < self.duration_s:
            i = self.at(t_meas)
            nx, ny = rng.normal(0.0, self.pos_noise_m, 2)
            ve_n, vn_n = rng.normal(0.0, self.vel_noise_mps, 2)
            psi_meas = T["psi"][i] + rng.normal(0.0, self.yaw_noise_rad)
            rate = T["r"][i] + rng.normal(0.0, self.rate_noise_radps)
            x_m, y_m = T["X"][i] + nx, T["Y"][i] + ny
            if self.jump_at_s is not None and not jumped and t_meas >= self.jump_at_s:
                x_m += 100.0
                jumped = True
            if self.offset_from_s is not None and t_meas >= self.offset_from_s:
                y_m += 3.0
            c, sn = math.cos(T["psi"][i]), math.sin(T["psi"][i])
            lat, lon = to_geo(x_m, y_m)
            fields = {
                "lat_deg": lat,
                "lon_deg": lon,
                "height_m": 0.0,
                "vel_north_mps": T["vx"][i] * sn + vn_n,
                "vel_east_mps": T["vx"][i] * c + ve_n,
                "azimuth_rad": (math.pi / 2.0 - psi_meas) % (2.0 * math.pi),
                "azimuth_rate_radps": -rate,
                "ins_status": 3,
                "position_type": 56,
                "_t_meas": t_meas,
            }
            if self.bad_status is not None and self.bad_status[0] <= t_meas < self.bad_status[1]:
                fields["ins_status"] = 1
            if self.dropout is None or not (self.dropout[0] <= t_meas < self.dropout[1]):
                pending.append((t_meas + self.latency_s + rng.uniform(0.0, self.jitter_s), fields))
            t_meas += self.ins_period_s
        n_ctrl = int(self.duration_s / self.ctrl_period_s)
        out: dict[str, dict[str, list]] = {
            name: {k: [] for k in ("t", "x", "pos", "vel", "yaw", "pos_std", "healthy")}
            for name in estimators
        }
        k_ins = 0
        self.n_delivered = 0
        for k in range(n_ctrl):
            now = k * self.ctrl_period_s
            i = self.at(now)
            # 1. frames read this cycle: INS that arrived since the last instant, then wheel speeds, legs
            while k_ins < len(pending) and pending[k_ins][0] <= now:
                arrival, f = pending[k_ins]
                k_ins += 1
                self.n_delivered += 1
                f = dict(f)
                tm = f.pop("_t_meas")
                measured = clock.update((GPS_SOW0 + tm) % SECONDS_PER_WEEK, arrival)
                sample = InsSample(t_s=now, measured_t_s=measured if self.stamp_measured else None, **f)
                for est in estimators.values():
                    est.on_ins(sample)
            vx, r, kk = T["vx"][i], T["r"][i], T["k"][i]
            lam_mean = T["a"][i] / (9.81 * 1.2801 * 23.99)
            steer = np.zeros(4)
            for j, (xi, yi) in enumerate(WHEEL_XY):
                vix, viy = vx - yi * r, xi * r
                steer[j] = math.atan2(xi * kk, 1.0 - yi * kk)
                v_roll = math.hypot(vix, viy)
                w = v_roll / (PARAMS.wheel_radius_m * (1.0 + self.radius_error))
                w *= 1.0 + lam_mean + rng.normal(0.0, self.slip_noise)
                w += rng.normal(0.0, self.wheel_noise_radps)
                for est in estimators.values():
                    est.on_wheel_speed(j, w)
            for est in estimators.values():
                est.on_leg_poses([0.0] * 4, [0.0] * 4, list(steer + steer_bias))
            # 2. the estimate at the control instant vs the truth
            for name, est in estimators.items():
                if not est.has_ins:
                    continue
                x = est.state(now)
                o = out[name]
                o["t"].append(now)
                o["x"].append(x)
                o["pos"].append(math.hypot(x[0] - T["X"][i], x[1] - T["Y"][i]))
                o["vel"].append(math.hypot(x[3] - T["vx"][i], x[4] - T["vy"][i]))
                o["yaw"].append(abs(x[2] - T["psi"][i]))
                o["pos_std"].append(getattr(est, "position_std_m", math.nan))
                o["healthy"].append(getattr(est, "healthy", True))
            # 3. the torques applied until the next instant (plant 5 % heavier than the model)
            w_nom = vx / PARAMS.wheel_radius_m
            ts = PARAMS.viscous_nms * w_nom + PARAMS.coulomb_nm * math.tanh(
                w_nom / PARAMS.coulomb_smoothing_radps
            )
            a_next = T["a"][min(i + 10, len(T["a"]) - 1)]
            u = (1.05 * VEHICLE.mass_eff_kg * PARAMS.wheel_radius_m * a_next / 4.0 + ts) / PARAMS.k_motor
            u_all = u + rng.normal(0.0, 0.02, 4)
            for est in estimators.values():
                if hasattr(est, "on_torque"):
                    est.on_torque(u_all, now)
        return {name: {key: np.asarray(v) for key, v in o.items()} for name, o in out.items()}


def kalman(**cfg) -> KalmanEstimator:
    est = KalmanEstimator(to_local, D0, KalmanConfig(**cfg), VEHICLE)
    est.set_initial_yaw(0.0)
    return est


def raw() -> StateEstimator:
    est = StateEstimator(to_local, D0)
    est.set_initial_yaw(0.0)
    return est


def after(res: dict[str, np.ndarray], key: str, t0: float = 1.0) -> np.ndarray:
    return res[key][res["t"] >= t0]


def rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


# ---- accuracy and latency compensation --------------------------------------------------------------
@pytest.mark.parametrize("latency_s", [0.02, 0.05])
def test_estimate_at_now_beats_raw_ins_with_latency(latency_s):
    """Line + arc with delayed INS: the filter at the control instant vs today's estimator (raw INS,
    dead-reckoned from the arrival time) and vs the same filter fusing at the arrival time."""
    kf, base = kalman(), raw()
    sim = Sim(latency_s=latency_s)
    res = sim.run({"kf": kf, "raw": base})
    res_arrival = Sim(latency_s=latency_s, stamp_measured=False).run({"kf": kalman()})["kf"]
    k, r = res["kf"], res["raw"]
    pos_kf, pos_raw, pos_arr = rms(after(k, "pos")), rms(after(r, "pos")), rms(after(res_arrival, "pos"))
    # measured (seed 1): kf 1.9 mm at both latencies; raw 36 / 55 mm; kf at arrival time 35 / 61 mm
    assert pos_kf < 0.005
    assert pos_kf < 0.15 * pos_raw
    assert pos_kf < 0.2 * pos_arr
    assert after(k, "pos").max() < 0.01
    # velocity: the raw INS is off by its 0.02 m/s noise plus the latency; the filter by ~3 mm/s
    assert rms(after(k, "vel")) < 0.3 * 0.02
    assert rms(after(k, "vel")) < 0.2 * rms(after(r, "vel"))
    assert math.degrees(after(k, "yaw").max()) < 0.15
    assert kf.counters == {}
    assert kf.healthy
    assert kf.diagnostics()["ins_fused"] == sim.n_delivered - 1  # every sample but the initialising one


def test_wheel_scale_and_accel_bias_are_learned():
    """The truth's tyres are 0.4 % larger than the model's (k_w -> ~+0.004 with the acceleration slip);
    the plant is 5 % heavier than the model (the torques over-predict the 0.5 m/s^2 ramp by 0.025 m/s^2):
    b_ax stays small."""
    kf = kalman()
    Sim().run({"kf": kf})
    d = kf.diagnostics()
    assert 0.002 < d["state"]["k_w"] < 0.006
    assert d["std"]["k_w"] < 0.002
    assert abs(d["state"]["b_ax"]) < 0.3


def test_nis_is_consistent_when_the_noise_model_matches():
    """Mean NIS of the 6-dof INS innovation with the filter's noise figures in the sim: chi2(6) mean is 6;
    measured 4.8 and 4.5 for seeds 1, 2 (the random walks on r and v are conservative for a smooth path)."""
    for seed in (1, 2):
        kf = kalman(wheel_speed_std_radps=0.02, wheel_slip_std_frac=0.002)
        Sim(vel_noise_mps=0.03, seed=seed).run({"kf": kf})
        nis = kf.diagnostics()["ins_nis_mean"]
        assert 3.0 < nis < 9.0


# ---- outliers --------------------------------------------------------------------------------------
def test_a_100_m_jump_is_gated_and_counted_and_changes_nothing():
    clean, jumped = kalman(), kalman()
    a = Sim(latency_s=0.05).run({"kf": clean})["kf"]
    b = Sim(latency_s=0.05, jump_at_s=6.0).run({"kf": jumped})["kf"]
    assert jumped.counters == {"ins_gated": 1}
    assert "ins_gated" not in clean.counters
    dx = np.abs(b["x"][:, :6] - a["x"][:, :6])
    assert np.hypot(dx[:, 0], dx[:, 1]).max() < 0.02  # measured 0.3 mm
    assert dx[:, 3].max() < 0.01
    assert after(b, "pos").max() < 0.01
    assert jumped.diagnostics()["ins_nis"] < 30.0  # the last NIS is an ordinary one again


def test_persistent_offset_reinitialises_after_n_rejections():
    """From 6 s on the INS reports a position 3 m away (a re-fix to another solution): the filter gates
    ``reinit_after_rejections`` samples, then restarts from the INS and follows it."""
    kf = kalman(reinit_after_rejections=10)
    res = Sim(offset_from_s=6.0, duration_s=8.0).run({"kf": kf})["kf"]
    assert kf.counters == {"ins_gated": 10, "ins_reinit": 1}
    sim = Sim(duration_s=8.0)
    sim.simulate_truth()
    i = sim.at(res["t"][-1])
    x = res["x"][-1]
    assert math.hypot(x[0] - sim.truth["X"][i], x[1] - (sim.truth["Y"][i] + 3.0)) < 0.01
    assert kf.healthy


def test_bad_ins_status_is_rejected_and_counted():
    kf = kalman()
    res = Sim(bad_status=(6.0, 7.0), duration_s=8.0).run({"kf": kf})["kf"]
    assert kf.counters == {"ins_bad_status": 50}
    assert after(res, "pos").max() < 0.01  # 1 s of dead reckoning in between
    assert kf.healthy


def test_position_type_sets_the_position_noise_and_unknown_types_are_rejected():
    kf = kalman()
    kf.on_ins(_sample(0.0, 0.0, 0.0, position_type=53))  # INS_PSRSP: single point, 1.2 m
    assert math.isclose(kf.position_std_m, 1.2)
    assert not kf.healthy
    kf.on_ins(_sample(0.02, 0.0, 0.0, position_type=16))  # SINGLE (not an INS solution type)
    assert kf.counters == {"ins_bad_position_type": 1}


# ---- dropout ---------------------------------------------------------------------------------------
def test_short_dropout_dead_reckons_within_bounds():
    kf = kalman()
    res = Sim(dropout=(6.0, 6.5), duration_s=8.0).run({"kf": kf})["kf"]
    m = (res["t"] >= 6.0) & (res["t"] <= 6.6)
    assert res["pos"][m].max() < 0.01  # measured 3 mm (in the arc)
    assert res["pos_std"][m].max() > res["pos_std"][res["t"] < 5.9].min()  # the covariance grew
    assert res["healthy"].all()
    assert kf.counters == {}


def test_long_dropout_makes_the_estimator_unhealthy_and_the_ins_restores_it():
    d = (3.0, 23.0)
    kf = kalman()
    res = Sim(dropout=d, duration_s=26.0).run({"kf": kf})["kf"]
    t, std, healthy = res["t"], res["pos_std"], res["healthy"]
    m = (t >= d[0]) & (t < d[1])
    assert np.all(np.diff(std[m]) >= -1e-6)  # grows monotonically while dead-reckoning
    assert not healthy[m].all()
    t_unhealthy = t[m][~healthy[m]][0] - d[0]
    assert 2.0 < t_unhealthy < 20.0  # measured 12.9 s at 1 m/s with the default 0.05 m bound
    assert np.all(res["pos"][m] < 3.0 * std[m] + 0.005)  # the covariance covers the drift
    assert healthy[-1] and std[-1] < 0.01  # the INS is back (its first sample passes the wide gate)
    assert kf.counters == {}


def test_position_std_bound_is_configurable():
    kf = kalman(max_position_std_m=0.01)
    res = Sim(dropout=(3.0, 8.0), duration_s=9.0).run({"kf": kf})["kf"]
    assert not res["healthy"][(res["t"] > 3.0) & (res["t"] < 8.0)].all()


# ---- small behaviours: API parity with StateEstimator, timing, bad input ---------------------------
def _sample(t_s, x_m, y_m, *, measured=None, az_deg=90.0, v_east=0.0, rate=0.0, **kw):
    lat, lon = to_geo(x_m, y_m)
    return InsSample(
        t_s=t_s,
        lat_deg=lat,
        lon_deg=lon,
        height_m=0.0,
        vel_north_mps=0.0,
        vel_east_mps=v_east,
        azimuth_rad=math.radians(az_deg),
        azimuth_rate_radps=rate,
        measured_t_s=measured,
        **kw,
    )


def test_same_api_as_state_estimator():
    kf = KalmanEstimator(to_local, D0)  # vehicle constants from the shipped robot.toml
    assert not kf.has_ins and not kf.healthy and kf.poses is None
    with pytest.raises(RuntimeError):
        kf.state(0.0)
    for i, w in enumerate([1.0, 2.0, 3.0, 4.0]):
        kf.on_wheel_speed(i, w)
    np.testing.assert_allclose(kf.wheel_speed_radps, [1.0, 2.0, 3.0, 4.0])
    kf.on_leg_poses([0.1] * 4, [0.2] * 4, [0.01, 0.0, 0.01, 0.0])
    assert math.isclose(kf.poses.track_m, D0 + 0.2)
    kf.set_initial_yaw(math.radians(175.0))
    kf.on_ins(_sample(0.0, 1.0, 2.0, az_deg=-89.98 + 360.0))  # psi = 179.98 deg
    assert kf.has_ins
    x = kf.state()
    assert x.shape == (10,)
    np.testing.assert_allclose(x[:3], [1.0, 2.0, math.radians(179.98)], atol=1e-9)
    np.testing.assert_allclose(x[6:], [1.0, 2.0, 3.0, 4.0])
    for k in range(1, 5):  # psi = 180.02 deg (-179.98): the estimate stays continuous across pi
        kf.on_ins(_sample(0.02 * k, 1.0, 2.0, az_deg=-90.02 + 360.0))
    assert math.radians(180.0) < kf.state(0.08)[2] < math.radians(180.03)
    assert kf.covariance.shape == (N_S, N_S)
    d = kf.diagnostics()
    assert set(d["std"]) == set(d["state"]) and d["counters"] == kf.counters
    assert KalmanEstimator.unwrap_yaw(-math.pi + 0.1, math.pi) == pytest.approx(math.pi + 0.1)


def test_delayed_sample_updates_the_past_and_the_state_is_predicted_to_now():
    """At rest, then a delayed INS says the robot was 5 cm east 40 ms ago moving east at 1 m/s: the
    estimate at now (a few cm further on) is what the re-filtered history gives, not the old sample."""
    kf = kalman(ins_position_std_m=0.05, ins_velocity_std_mps=0.3)
    kf.on_ins(_sample(0.0, 0.0, 0.0, measured=0.0))
    for k in range(1, 6):
        kf.state(0.02 * k)
    x_before = kf.state(0.1)
    kf.on_ins(_sample(0.1, 0.05, 0.0, measured=0.06, v_east=1.0))
    x = kf.state(0.1)
    assert x[0] > 0.01 + x_before[0]  # moved east
    assert x[3] > 0.2  # picked up the speed
    # a sample measured 40 ms ago but stamped at arrival moves the estimate less far (no prediction)
    kf2 = kalman(ins_position_std_m=0.05, ins_velocity_std_mps=0.3)
    kf2.on_ins(_sample(0.0, 0.0, 0.0, measured=0.0))
    for k in range(1, 6):
        kf2.state(0.02 * k)
    kf2.on_ins(_sample(0.1, 0.05, 0.0, measured=0.1, v_east=1.0))
    assert kf2.state(0.1)[0] < x[0]


def test_history_is_bounded_and_too_old_or_out_of_order_samples_are_counted():
    kf = kalman(history_s=0.2)
    kf.on_ins(_sample(0.0, 0.0, 0.0))
    for k in range(1, 500):
        kf.state(0.02 * k)
    assert kf.history_len <= 0.2 / 0.02 + 2
    kf.on_ins(_sample(9.98, 0.0, 0.0, measured=9.5))  # 0.48 s old > history_s
    assert kf.counters == {"ins_too_old": 1}
    kf.on_ins(_sample(9.98, 0.0, 0.0, measured=9.9))
    kf.on_ins(_sample(9.98, 0.0, 0.0, measured=9.88))  # older than the last fused one
    kf.on_ins(_sample(9.98, 0.0, 0.0, measured=10.5))  # measured after it arrived: clock map is wrong
    assert kf.counters == {"ins_too_old": 1, "ins_out_of_order": 1, "ins_time_future": 1}
    kf2 = kalman(history_s=10.0, max_history_nodes=16)
    kf2.on_ins(_sample(0.0, 0.0, 0.0))
    for k in range(1, 100):
        kf2.state(0.02 * k)
    assert kf2.history_len == 16


def test_bad_input_is_counted_and_never_raises():
    kf = kalman()
    kf.on_ins(_sample(0.0, 0.0, 0.0, measured=math.nan))
    kf.on_ins(InsSample(0.0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert not kf.has_ins
    kf.on_ins(_sample(0.0, 0.0, 0.0))
    kf.on_wheel_speed(0, math.inf)
    kf.on_wheel_speed(7, 1.0)
    kf.on_torque([0.0, math.nan, 0.0, 0.0], 0.02)
    kf.on_torque([0.0, 0.0], 0.02)
    kf.on_leg_poses([0.0] * 4, [0.0] * 4, [math.nan] * 4)
    x = kf.state(math.nan)
    assert np.all(np.isfinite(x))
    assert kf.counters == {
        "ins_invalid": 2,
        "wheel_invalid": 1,
        "wheel_index_invalid": 1,
        "torque_invalid": 2,
        "poses_invalid": 1,
        "time_invalid": 1,
    }


def test_a_spinning_wheel_is_gated():
    kf = kalman()
    kf.on_ins(_sample(0.0, 0.0, 0.0, v_east=1.0))
    w = 1.0 / PARAMS.wheel_radius_m
    for k in range(1, 50):
        kf.on_ins(_sample(0.02 * k, 0.02 * k, 0.0, v_east=1.0))
        for i in range(4):
            kf.on_wheel_speed(i, 3.0 * w if (i == 1 and k > 25) else w)
        kf.state(0.02 * k)
    assert kf.counters.get("wheel_gated", 0) >= 20
    assert abs(kf.state()[3] - 1.0) < 0.02


def test_torque_drives_the_prediction():
    """Without any measurement after the first, 1 N m on each motor accelerates at
    (4 k / R - T_s) / m_eff = 4.4 m/s^2 (capped by max_accel_mps2)."""
    kf = kalman()
    kf.on_ins(_sample(0.0, 0.0, 0.0))
    kf.on_torque([1.0] * 4, 0.0)
    x = kf.state(0.1)
    a_expected = 4.0 * VEHICLE.k_motor / (VEHICLE.wheel_radius_m * VEHICLE.mass_eff_kg)
    assert x[3] == pytest.approx(a_expected * 0.1, rel=0.05)


def test_chi2_quantile():
    for dof, exact in ((2, 13.816), (5, 20.515), (6, 22.458)):  # p = 0.999
        assert chi2_quantile(0.999, dof) == pytest.approx(exact, rel=0.025)


def test_config_is_validated():
    with pytest.raises(ValueError):
        KalmanConfig(ins_position_std_m=0.0)
    with pytest.raises(ValueError):
        KalmanConfig(history_s=-1.0)
    with pytest.raises(ValueError):
        KalmanConfig(ins_gate_probability=1.0)


# ---- GnssClock ------------------------------------------------------------------------------------
def test_gnss_clock_takes_the_minimum_offset_over_jitter():
    rng = np.random.default_rng(3)
    clock = GnssClock(window=50, latency_floor_s=0.02)
    offset = 1234.5  # service clock minus GNSS time
    errs = []
    for k in range(300):
        g = 100000.0 + 0.02 * k
        arrival = g + offset + 0.02 + rng.exponential(0.01)
        t = clock.update(g, arrival)
        errs.append(t - (g + offset))
    errs = np.asarray(errs[50:])
    assert np.all(errs >= -1e-9)  # never later than the truth: the minimum is an undelayed frame
    assert errs.max() < 0.002  # jitter of 10 ms mean is removed
    assert clock.offset_s == pytest.approx(offset + 0.02, abs=0.002)
    assert clock.to_service_s(100000.0) == pytest.approx(100000.0 + offset, abs=0.002)


def test_gnss_clock_handles_week_rollover_and_late_samples_across_it():
    clock = GnssClock(latency_floor_s=0.0)
    sows = [SECONDS_PER_WEEK - 0.04, SECONDS_PER_WEEK - 0.02, 0.0, 0.02]
    times = [clock.update(s, 10.0 + 0.02 * k) for k, s in enumerate(sows)]
    np.testing.assert_allclose(np.diff(times), 0.02, atol=1e-6)
    assert clock.counters == {"week_rollover": 1}
    late = clock.update(SECONDS_PER_WEEK - 0.01, 10.1)  # delivered late, measured before the rollover
    assert late == pytest.approx(times[1] + 0.01, abs=1e-6)
    assert clock.update(math.nan, 1.0) is None and clock.update(-1.0, 1.0) is None
    assert clock.counters == {"week_rollover": 1, "invalid": 2}


def test_gnss_clock_follows_a_step_of_the_offset_after_the_window():
    clock = GnssClock(window=10)
    for k in range(20):
        clock.update(1000.0 + 0.02 * k, 5.0 + 0.02 * k)
    assert clock.offset_s == pytest.approx(5.0 - 1000.0)
    for k in range(20, 40):  # the service clock jumps 1 s forward
        clock.update(1000.0 + 0.02 * k, 6.0 + 0.02 * k)
    assert clock.offset_s == pytest.approx(6.0 - 1000.0)
