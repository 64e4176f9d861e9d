"""The plant's imperfections behave as configured: INS errors (RMS, correlation, seed), INS latency and GNSS
time, drive torque lag and ripple, encoder quantisation, cylinder position loop; sim with a profile."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from hil_gateway.can.buses import CanBuses
from hil_gateway.can.cia402 import Controlword
from hil_gateway.can.codec import Codec
from hil_gateway.can.config import config_from_dict, load_can_config
from hil_gateway.control.config import ControllerConfig
from hil_gateway.hil.report import write_metrics
from hil_gateway.hil.sim import run_closed_loop
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.geodesy import EnuOrigin, geodetic_to_enu
from hil_gateway.world.scenario import load_scenario
from plant_emulator.bench import BenchClient
from plant_emulator.config import EmulatorConfig
from plant_emulator.cylinder import follow_target
from plant_emulator.drive import DriveConfig, WheelDrive
from plant_emulator.emulator import Emulator
from plant_emulator.ins import (
    DEFAULT_GPS_EPOCH_S,
    SECONDS_PER_WEEK,
    GaussMarkov,
    InsConfig,
    InsErrors,
    InsModel,
)
from plant_emulator.profile import load_plant_profile

PARAMS = load_robot_params()
ORIGIN = EnuOrigin(39.970, 116.316, 50.0)
_channels = itertools.count()


def still(psi: float = 0.3) -> np.ndarray:
    return np.array([5.0, -2.0, psi, 0.0, 0.0, 0.0, 0, 0, 0, 0], dtype=float)


def errors(model: InsModel, n: int, dt_s: float = 0.02) -> np.ndarray:
    """(n, 4) east, north position error (m), east velocity error (m/s), heading error (rad)."""
    out = []
    st = still()
    for k in range(n):
        s = model.solution(k * dt_s, st)
        e, nn, _ = geodetic_to_enu(s.lat_deg, s.lon_deg, s.height_m, model.config.origin)
        psi = math.pi / 2.0 - s.azimuth_rad
        out.append((e - st[0], nn - st[1], s.east_mps, math.remainder(psi - st[2], 2 * math.pi)))
    return np.array(out)


def test_ins_errors_have_the_configured_rms_and_correlation():
    tau = 0.2  # short correlation so 4000 samples (80 s) hold 400 correlation times
    errors_cfg = InsErrors(
        position_rms_m=0.01,
        position_correlation_s=tau,
        velocity_rms_mps=0.02,
        velocity_correlation_s=tau,
        roll_pitch_rms_rad=math.radians(0.015),
        heading_rms_rad=math.radians(0.05),
        heading_correlation_s=tau,
    )
    cfg = InsConfig(origin=ORIGIN, errors=errors_cfg, seed=11)
    e = errors(InsModel(cfg), 4000)
    rms = np.sqrt(np.mean(e**2, axis=0))
    assert rms == pytest.approx([0.01, 0.01, 0.02, math.radians(0.05)], rel=0.15)
    lag1 = [np.corrcoef(e[:-1, i], e[1:, i])[0, 1] for i in range(4)]
    assert lag1 == pytest.approx([math.exp(-0.02 / tau)] * 4, abs=0.03)  # first-order Gauss-Markov
    white = errors(InsModel(InsConfig(origin=ORIGIN, errors=InsErrors(position_rms_m=0.01), seed=2)), 4000)
    assert abs(np.corrcoef(white[:-1, 0], white[1:, 0])[0, 1]) < 0.05
    assert np.sqrt(np.mean(white[:, 0] ** 2)) == pytest.approx(0.01, rel=0.1)


def test_bitnaza_ins_errors_over_many_seeds_have_the_datasheet_rms():
    """The ensemble over 3000 seeds at one instant: each process starts stationary, with the profile's RMS."""
    p = load_plant_profile("bitnaza").ins
    base = dict(origin=ORIGIN, errors=p)
    e = np.vstack([errors(InsModel(InsConfig(**base, seed=s)), 1) for s in range(3000)])
    rms = np.sqrt(np.mean(e**2, axis=0))
    assert rms == pytest.approx([0.01, 0.01, 0.02, math.radians(0.05)], rel=0.08)
    # correlated: over one control period the error hardly moves (white noise would change by rms sqrt 2)
    one = errors(InsModel(InsConfig(**base, seed=5)), 200)
    step = np.sqrt(np.mean(np.diff(one[:, 0]) ** 2))
    assert step < 0.15 * p.position_rms_m


def test_ins_errors_are_reproducible_per_seed():
    e = InsErrors(position_rms_m=0.01, position_correlation_s=5.0, velocity_rms_mps=0.02)
    cfg = dict(origin=ORIGIN, errors=e)
    a = errors(InsModel(InsConfig(**cfg, seed=7)), 50)
    b = errors(InsModel(InsConfig(**cfg, seed=7)), 50)
    c = errors(InsModel(InsConfig(**cfg, seed=8)), 50)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_gauss_markov_zero_rms_draws_nothing():
    rng = np.random.default_rng(0)
    before = rng.bit_generator.state
    assert np.all(GaussMarkov(3, 0.0, 1.0).sample(0.0, rng) == 0.0)
    assert rng.bit_generator.state == before


def test_ins_solution_carries_the_measurement_time_and_arrives_latency_later():
    latency = 0.02
    model = InsModel(
        InsConfig(origin=ORIGIN, errors=InsErrors(latency_s=latency, velocity_rms_mps=0.02), seed=1)
    )
    codec = Codec(load_can_config())
    got = []
    for k in range(1, 501):  # 0.5 s at the 1 ms physics grid
        t = k * 0.001
        for name, sol in model.measure(t, still()):
            if name == "inspvacmp":
                got.append((t, sol))
    assert len(got) == 24  # measured at 0.02 .. 0.48 s, the last one arrives at 0.50 s
    for t_arrival, sol in got:
        assert t_arrival - sol.stamp_s == pytest.approx(latency)
        assert sol.gps_seconds == pytest.approx((DEFAULT_GPS_EPOCH_S + sol.stamp_s) % SECONDS_PER_WEEK)
        dec = None
        for frame in codec.encode_ins_pva(**sol.inspvacmp_fields()):
            dec = codec.decode(frame, "drive") or dec
        # the MessageTime field (1 ms resolution) is the GNSS time of the measurement, not of the sending
        week_s = (DEFAULT_GPS_EPOCH_S + t_arrival - latency) % SECONDS_PER_WEEK
        assert dec.signals["gps_week_time_s"] == pytest.approx(week_s, abs=0.0011)


def test_emulator_sends_the_bitnaza_ins_with_its_latency_and_gnss_time():
    k = next(_channels)
    cfg = config_from_dict(
        {
            "buses": {
                "drive": {"interface": "virtual", "channel": f"imp_drive_{k}"},
                "leg": {"interface": "virtual", "channel": f"imp_leg_{k}"},
            }
        }
    )
    sc = load_scenario("test1")
    with CanBuses(cfg) as eb, CanBuses(cfg) as cb:
        emu = Emulator(
            cfg, PARAMS, sc, eb, EmulatorConfig(clock="lockstep"), plant=load_plant_profile("bitnaza"), seed=0
        )
        assert emu.physics.params.mass_kg == pytest.approx(1.05 * PARAMS.mass_kg)
        assert emu.drives[0].config.torque_time_constant_s == 0.004
        client = BenchClient(cfg, cb, pump=lambda: emu.poll(0.0))
        client.nmt("start")
        client.sync()  # period 1: the first solution (measured at 0.02 s) is still on its way
        times = []
        for _ in range(10):
            got = client.sync(["INSPVACMP"])
            times.append((emu.t_s, got["INSPVACMP"].signals["gps_week_time_s"]))
    # after SYNC k the plant is at k T; the INS solution it sent then was measured 20 ms earlier
    for t_plant, week_s in times:
        assert week_s == pytest.approx((DEFAULT_GPS_EPOCH_S + t_plant - 0.02) % SECONDS_PER_WEEK, abs=0.0011)
    assert emu.models.summary()["ins_latency_s"] == 0.02


def test_drive_torque_lag_is_first_order_behind_the_slew():
    cfg = DriveConfig(torque_rate_limit_nm_per_s=1e9, torque_time_constant_s=0.004)
    d = WheelDrive(node_id=1, config=cfg)
    d.nmt.state = d.nmt.state.OPERATIONAL
    for cw in (0x06, Controlword.ENABLE_OPERATION):
        d.receive_rpdo(cw, 5.0, 0.0)
        d.sync()
    torque = [d.update(0.001) for _ in range(20)]
    t = 0.001 * np.arange(1, 21)
    assert torque == pytest.approx(5.0 * (1.0 - np.exp(-t / 0.004)), rel=1e-9)
    assert torque[3] == pytest.approx(5.0 * (1 - math.exp(-1)), rel=1e-9)  # 63 % after one tau
    # the slew limit still applies to the set-point the loop follows
    slow_cfg = DriveConfig(torque_rate_limit_nm_per_s=1000.0, torque_time_constant_s=0.004)
    slow = WheelDrive(node_id=2, config=slow_cfg)
    slow.nmt.state = slow.nmt.state.OPERATIONAL
    for cw in (0x06, Controlword.ENABLE_OPERATION):
        slow.receive_rpdo(cw, 5.0, 0.0)
        slow.sync()
    out = [slow.update(0.001) for _ in range(5)]
    assert slow.torque_reference_nm == pytest.approx(5.0) and out[-1] < 5.0
    assert max(np.diff([0.0, *out])) <= 1.0 + 1e-12
    slow.fault(0x2310)  # leaving OPERATION ENABLED drops the torque and the loop's set-point at once
    assert slow.update(0.001) == 0.0 and slow.torque_reference_nm == 0.0


def test_torque_ripple_has_the_configured_size_and_period():
    cfg = DriveConfig(torque_rate_limit_nm_per_s=1e9, torque_ripple_fraction=0.02, torque_ripple_per_rev=2)
    d = WheelDrive(node_id=1, config=cfg, ripple_phase_rad=0.4)
    d.nmt.state = d.nmt.state.OPERATIONAL
    for cw in (0x06, Controlword.ENABLE_OPERATION):
        d.receive_rpdo(cw, 4.0, 0.0)
        d.sync()
    theta = np.linspace(0.0, 2 * math.pi, 400, endpoint=False)
    produced = np.array([d.update(0.001, th) for th in theta])
    assert d.torque_actual_nm == 4.0  # what TPDO1 reports: no ripple
    assert np.max(produced) == pytest.approx(4.0 * 1.02, rel=1e-4)
    assert np.min(produced) == pytest.approx(4.0 * 0.98, rel=1e-4)
    assert np.mean(produced) == pytest.approx(4.0, rel=1e-9)
    assert produced[0] == pytest.approx(produced[200])  # two cycles per motor revolution


def test_encoder_quantises_the_wheel_speed_and_position():
    cfg = DriveConfig(encoder_counts_per_rev=10000, gear_ratio=40.0)
    d = WheelDrive(node_id=1, config=cfg)
    d.sample(0.0)
    w = 12.3456  # rad/s at the wheel
    for _ in range(20):
        d.rotate(0.001, w)
    tp = d.sample(0.02)
    count_rad = 2 * math.pi / 10000
    assert tp.position_counts == math.floor(40.0 * w * 0.02 / count_rad)
    counts_per_period = tp.velocity_actual_rad_s / (count_rad / 0.02)
    assert counts_per_period == pytest.approx(round(counts_per_period))  # whole counts per sample interval
    assert abs(tp.wheel_speed_rad_s - w) <= count_rad / 0.02 / 40.0 + 1e-12
    assert tp.wheel_speed_rad_s != w


def test_cylinder_position_loop():
    lo, hi, v, tau = -0.06, 0.95, 0.2, 0.05
    # small error: exponential approach; large error: the velocity limit first
    small = follow_target(np.array([0.0]), np.array([0.002]), 0.05, v, lo, hi, tau)
    assert small[0] == pytest.approx(0.002 * (1 - math.exp(-1)))
    big = follow_target(np.array([0.0]), np.array([0.5]), 0.1, v, lo, hi, tau)
    assert big[0] == pytest.approx(0.02)  # 0.1 s at 0.2 m/s, still far from the goal
    # one step of m dt is m steps of dt (the physics integrates a chunk in one call)
    x = np.array([0.0, 0.3])
    for _ in range(50):
        x = follow_target(x, np.array([0.012, 0.29]), 0.001, v, lo, hi, tau)
    one = follow_target(np.array([0.0, 0.3]), np.array([0.012, 0.29]), 0.05, v, lo, hi, tau)
    assert x == pytest.approx(one, abs=1e-12)
    # it settles on the goal exactly (so the legs stop being recomputed)
    assert follow_target(np.array([0.0]), np.array([0.01]), 2.0, v, lo, hi, tau)[0] == 0.01
    # tau = 0: the cylinder runs at the limit, as before
    assert follow_target(np.array([0.0]), np.array([0.002]), 0.005, v, lo, hi)[0] == pytest.approx(0.001)


def test_short_sim_with_bitnaza_writes_the_plant_object(tmp_path):
    sc = load_scenario("test1", wheel_radius_m=PARAMS.wheel_radius_m)
    res = run_closed_loop(sc, PARAMS, ControllerConfig.preset("no1"), duration_s=1.0, plant="bitnaza", seed=1)
    m = json.loads(write_metrics(res.metrics, tmp_path).read_text())
    p = m["plant"]
    assert p["profile"] == "bitnaza" and p["seed"] == 1 and p["sim_io"] == "emulated"
    assert (p["ins_position_noise_m"], p["ins_velocity_noise_mps"], p["ins_latency_s"]) == (0.01, 0.02, 0.02)
    assert p["ins_heading_noise_deg"] == pytest.approx(0.05)
    assert m["errors_measured_on"] == "plant" and m["feedback_errors"] == {}
    # the mission starts with the first INS solution (aligned to the robot's arc length) and ends at 1 s
    assert 45 <= m["cycles"] <= 50 and not m["diverged"]
    a = res.log.arrays()
    # the errors are on the plant's true pose, the controller was given the estimate
    assert not np.allclose(a["x"][:, :2], a["x_meas"][:, :2])
    assert np.allclose(a["error"][:, :2], a["x"][:, :2] - a["x_ref"][:, :2])
    assert np.max(np.abs(a["x"][:, :2] - a["x_meas"][:, :2])) < 0.2


def test_sim_runs_are_reproducible_per_seed():
    sc = load_scenario("test1", wheel_radius_m=PARAMS.wheel_radius_m)

    def run(seed):
        cfg = ControllerConfig.preset("no1")
        r = run_closed_loop(sc, PARAMS, cfg, duration_s=0.4, plant="bitnaza", seed=seed)
        return r.log.arrays()["x_meas"]

    a, b, c = run(2), run(2), run(3)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_emulated_io_with_ideal_sensors_tracks_like_the_direct_sim():
    """The sensor path (devices -> CAN codec -> estimator) adds nothing beyond the bus's resolution."""
    sc = load_scenario("test1", wheel_radius_m=PARAMS.wheel_radius_m)
    cfg = ControllerConfig.preset("no1")
    direct = run_closed_loop(sc, PARAMS, cfg, duration_s=1.0, plant="ideal").log.arrays()
    prof = load_plant_profile("ideal").with_overrides({"sim.io": "emulated"})
    emulated = run_closed_loop(sc, PARAMS, cfg, duration_s=1.0, plant=prof).log.arrays()
    assert np.max(np.abs(emulated["error"][:, :2])) < 0.002
    assert np.max(np.abs(emulated["x_meas"][:, :2] - emulated["x"][:, :2])) < 1e-3
    assert np.max(np.abs(direct["error"][:, :2])) < 0.002


def _enabled_drive(cfg: DriveConfig, node_id: int = 1) -> WheelDrive:
    d = WheelDrive(node_id=node_id, config=cfg, ripple_phase_rad=0.7)
    d.nmt.state = d.nmt.state.OPERATIONAL
    for cw in (0x06, Controlword.ENABLE_OPERATION):
        d.receive_rpdo(cw, 3.0, 0.0)
        d.sync()
    return d


def test_a_drives_chunk_of_steps_is_its_steps_one_by_one():
    """update_steps / rotate_steps (the plant's 5 ms chunk in one call per drive) give the torques and
    the encoder angle of one update / rotate per 1 ms step, to the bit (slew, lag and ripple on)."""
    cfg = DriveConfig(
        torque_rate_limit_nm_per_s=400.0,
        torque_time_constant_s=0.003,
        torque_ripple_fraction=0.03,
        torque_ripple_per_rev=3,
    )
    a, b = _enabled_drive(cfg), _enabled_drive(cfg)
    a.motor_angle_rad = b.motor_angle_rad = 1.25
    speed = 40.0 * 7.5  # motor rad/s
    chunk = a.update_steps(0.001, 5, a.motor_angle_rad, speed)
    one_by_one = [b.update(0.001, b.motor_angle_rad + speed * j * 0.001) for j in range(5)]
    assert chunk == one_by_one
    assert (a.torque_actual_nm, a.torque_reference_nm) == (b.torque_actual_nm, b.torque_reference_nm)
    wheel = np.array([7.5, 7.6, 7.4, 7.7, 7.9, 8.0])
    a.rotate_steps(0.001, wheel)
    for j in range(1, 6):
        b.rotate(0.001, float(0.5 * (wheel[j - 1] + wheel[j])))
    assert a.motor_angle_rad == b.motor_angle_rad
    a.fault(0x2310)  # not OPERATION ENABLED: no torque in any step of the chunk
    assert a.update_steps(0.001, 5, 0.0, speed) == [0.0] * 5
