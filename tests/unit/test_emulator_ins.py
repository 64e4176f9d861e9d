"""INS model: rates, pose -> WGS84, velocity / heading conventions, latency, noise."""

import math
import time

import numpy as np
import pytest

from hil_gateway.world.geodesy import EnuOrigin, geodetic_to_enu
from plant_emulator.clock import LockstepClock, RealtimeClock, make_clock
from plant_emulator.ins import InsConfig, InsErrors, InsModel


def state(x=0.0, y=0.0, psi=0.0, vx=0.0, vy=0.0, r=0.0):
    return np.array([x, y, psi, vx, vy, r, 0, 0, 0, 0], dtype=float)


def run(model, duration_s, dt_s=0.001, st=None):
    out = []
    for k in range(round(duration_s / dt_s) + 1):
        out += [(k * dt_s, n, s) for n, s in model.measure(k * dt_s, st if st is not None else state())]
    return out


def test_default_rates_over_one_second():
    out = run(InsModel(), 1.0)  # outputs at k / rate, k >= 1
    names = [n for _, n, _ in out]
    assert names.count("inspvacmp") == 50
    assert names.count("position_rapid") == 10
    assert names.count("cog_sog") == 10


def test_default_origin_is_paper_test_site():
    sol = InsModel().solution(0.0, state())
    assert sol.lat_deg == pytest.approx(39.970)
    assert sol.lon_deg == pytest.approx(116.316)


def test_pose_maps_to_wgs84_and_back():
    origin = EnuOrigin(39.970, 116.316, 50.0)
    sol = InsModel(InsConfig(origin=origin)).solution(1.0, state(x=12.5, y=-30.0, psi=math.radians(30)))
    e, n, u = geodetic_to_enu(sol.lat_deg, sol.lon_deg, sol.height_m, origin)
    assert (e, n, u) == pytest.approx((12.5, -30.0, 0.0), abs=1e-6)
    assert math.degrees(sol.azimuth_rad) == pytest.approx(60.0)


def test_velocity_and_course_conventions():
    # heading north-west (yaw 135 deg), moving forward 2 m/s, turning left 0.1 rad/s
    sol = InsModel().solution(0.0, state(psi=math.radians(135), vx=2.0, r=0.1))
    assert sol.east_mps == pytest.approx(-math.sqrt(2))
    assert sol.north_mps == pytest.approx(math.sqrt(2))
    assert math.degrees(sol.azimuth_rad) == pytest.approx(315.0)
    assert math.degrees(sol.cog_rad) == pytest.approx(315.0)
    assert sol.sog_mps == pytest.approx(2.0)
    assert sol.azimuth_rate_rad_s == pytest.approx(-0.1)


def test_latency_delays_output():
    out = run(InsModel(InsConfig(errors=InsErrors(latency_s=0.005))), 0.1)
    first = [t for t, n, s in out if n == "inspvacmp"][0]
    assert first == pytest.approx(0.025)
    assert all(t - s.stamp_s == pytest.approx(0.005) for t, _, s in out)


def test_every_output_comes_on_its_grid_after_the_latency_and_a_disabled_one_never():
    """measure is called every 1 ms step and returns at once between outputs: what it delivers is each
    enabled output at every k / rate (measured then), at the first step after that plus the latency."""
    cfg = InsConfig(
        inspvacmp_rate_hz=50.0,
        position_rapid_rate_hz=8.0,
        cog_sog_rate_hz=0.0,
        errors=InsErrors(latency_s=0.0135),
    )
    out = run(InsModel(cfg), 1.0)
    for name, rate in (("inspvacmp", 50.0), ("position_rapid", 8.0)):
        got = [(t, s.stamp_s) for t, n, s in out if n == name]
        stamps = [k / rate for k in range(1, 1000) if k / rate + 0.0135 <= 1.0 + 1e-9]
        assert [s for _, s in got] == pytest.approx(stamps, abs=1e-9)
        assert [t for t, _ in got] == pytest.approx(
            [math.ceil((s + 0.0135) * 1e3 - 1e-6) / 1e3 for s in stamps]
        )
    assert not [n for _, n, _ in out if n == "cog_sog"]


def test_noise_is_seeded_and_has_the_configured_size():
    cfg = InsConfig(errors=InsErrors(position_rms_m=0.5), seed=3)
    origin = cfg.origin
    a = [InsModel(cfg).solution(0.0, state()) for _ in range(1)]
    b = [InsModel(cfg).solution(0.0, state()) for _ in range(1)]
    assert a == b
    m = InsModel(cfg)
    east = [
        geodetic_to_enu(s.lat_deg, s.lon_deg, s.height_m, origin)[0]
        for s in (m.solution(0.0, state()) for _ in range(400))
    ]
    assert 0.4 < np.std(east) < 0.6


def test_bad_ins_config():
    with pytest.raises(ValueError, match="inspvacmp_rate_hz"):
        InsConfig(inspvacmp_rate_hz=-1.0)


def test_lockstep_clock_counts_syncs():
    c = LockstepClock(period_s=0.02)
    for _ in range(5):
        c.on_sync()
    assert c.target_time_s() == pytest.approx(0.1)
    with pytest.raises(ValueError, match="clock"):
        make_clock("sundial", 0.02)
    assert make_clock("realtime", 0.02).target_time_s() >= 0.0


def test_the_realtime_clocks_unix_offset_is_read_once_a_second_and_follows_a_skip(monkeypatch):
    """The perception stand-in stamps in Unix time from the plant clock's offset: read from the clocks
    once per second of plant time (each read is a system call in User-Mode Linux), moved by a skip."""
    wall = {"mono": 100.0, "unix": 5000.0}
    reads = []

    def read(key):
        reads.append(key)
        return wall[key]

    monkeypatch.setattr(time, "monotonic", lambda: read("mono"))
    monkeypatch.setattr(time, "time", lambda: read("unix"))
    c = RealtimeClock()
    c.restart()  # plant time 0 = monotonic 100 s = Unix 5000 s
    assert c.unix_offset_s(0.0) == pytest.approx(5000.0)
    n = len(reads)
    for k in range(1, 50):  # 49 periods of 20 ms: the cached offset, no clock read
        wall["mono"] += 0.02
        wall["unix"] += 0.02
        assert c.unix_offset_s(k * 0.02) == pytest.approx(5000.0)
    assert len(reads) == n
    c.skip(0.3)  # plant time falls 0.3 s behind the wall: each plant time is 0.3 s later in Unix time
    assert c.unix_offset_s(0.98) == pytest.approx(5000.3) and len(reads) == n
    wall["mono"] += 0.02
    wall["unix"] += 0.02 + 2.0  # the Unix clock steps (NTP): followed at the next refresh
    assert c.unix_offset_s(1.0) == pytest.approx(5002.3) and len(reads) == n + 2
    c.restart()  # a restart forgets the offset
    assert c.unix_offset_s(0.0) == pytest.approx(wall["unix"]) and len(reads) == n + 5
