"""The emulator on python-can virtual buses, driven by the bench client (not the gateway), lockstep clock."""

import dataclasses
import itertools
import math
import time

import numpy as np
import pytest

from hil_gateway.can.buses import CanBuses
from hil_gateway.can.cia402 import Controlword
from hil_gateway.can.config import config_from_dict
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.geodesy import EnuOrigin, geodetic_to_enu
from hil_gateway.world.scenario import load_scenario
from plant_emulator.bench import BenchClient, model_prediction
from plant_emulator.config import EmulatorConfig, EmulatorConfigError
from plant_emulator.emulator import Emulator
from plant_emulator.profile import load_plant_profile

PARAMS = load_robot_params()
IDEAL = load_plant_profile("ideal")  # these tests compare the plant with the controller's model
_channels = itertools.count()


@pytest.fixture
def bench():
    k = next(_channels)
    cfg = config_from_dict(
        {
            "buses": {
                "drive": {"interface": "virtual", "channel": f"emu_drive_{k}"},
                "leg": {"interface": "virtual", "channel": f"emu_leg_{k}"},
            }
        }
    )
    sc = load_scenario("test4")
    emu_buses = CanBuses(cfg)
    cli_buses = CanBuses(cfg)
    emu = Emulator(cfg, PARAMS, sc, emu_buses, EmulatorConfig(clock="lockstep", start="rest"), plant=IDEAL)
    client = BenchClient(cfg, cli_buses, pump=lambda: emu.poll(0.0))
    yield emu, client
    emu_buses.shutdown()
    cli_buses.shutdown()


def state_of(d):
    return d.signals["statusword"] & 0x6F


def enable_drives(client, torque=0.0):
    states = client.enable_drives(torque)
    assert states == [[0x21] * 4, [0x23] * 4, [0x27] * 4], [[hex(s) for s in step] for step in states]


def test_boot_up_and_heartbeats(bench):
    emu, client = bench
    emu.start()
    got = client.collect()
    assert got["DRIVE1_HEARTBEAT"].signals["state_name"] == "boot_up"
    assert got["LEG4_CYL6_HEARTBEAT"].signals["state_name"] == "boot_up"
    client.nmt("start")
    for _ in range(6):  # 120 ms of plant time: at least one heartbeat period
        got = client.sync(["DRIVE1_TPDO1"])
    client.collect()
    for name in ("DRIVE3_HEARTBEAT", "LEG2_CYL1_HEARTBEAT"):
        hb = [d.signals["state_name"] for d in client.received if d.frame == name]
        assert hb[0] == "boot_up" and hb[-1] == "operational" and len(hb) >= 3


def test_torque_makes_velocity_rise_as_the_model_predicts(bench):
    emu, client = bench
    enable_drives(client)
    torque = 2.0
    speeds = []
    for _ in range(25):
        for w in range(1, 5):
            client.drive(w, Controlword.ENABLE_OPERATION, torque)
        got = client.sync(["DRIVE1_TPDO2", "DRIVE1_TPDO1"])
        speeds.append(got["DRIVE1_TPDO2"].signals["wheel_speed_radps"])
        assert got["DRIVE1_TPDO1"].signals["torque_nm"] == pytest.approx(torque, abs=0.005)
    # the model's own prediction from rest: 3 periods of zero torque (enable), then torque slewing at 1 kN m/s
    pred = model_prediction(PARAMS, emu.scenario.initial_state, 25, torque)
    w_hist = [w for w, _ in pred]  # wheel angle over the period / period = what the encoder reports
    x = pred[-1][1]
    assert speeds[-1] > 5.0  # it really accelerates
    assert np.all(np.diff(speeds) > 0)
    assert np.allclose(speeds, w_hist, rtol=0.01, atol=0.01)
    assert emu.physics.state[6] == pytest.approx(x[6], rel=1e-9)


def test_rpdo_timeout_faults_the_drive_and_drops_torque(bench):
    emu, client = bench
    enable_drives(client)
    for _ in range(5):
        for w in range(1, 5):
            client.drive(w, Controlword.ENABLE_OPERATION, 3.0)
        got = client.sync(["DRIVE2_TPDO1"])
    assert got["DRIVE2_TPDO1"].signals["torque_nm"] == pytest.approx(3.0, abs=0.005)
    states = []
    for _ in range(8):  # 160 ms of SYNCs without RPDOs; timeout is 100 ms
        got = client.sync(["DRIVE2_TPDO1"])
        states.append(
            (got["DRIVE2_TPDO1"].signals["statusword"] & 0x4F, got["DRIVE2_TPDO1"].signals["torque_nm"])
        )
    assert states[0] == (0x07, pytest.approx(3.0, abs=0.005))  # still enabled
    assert states[-1] == (0x08, 0.0)  # FAULT, no torque
    emcy = [d for d in client.received if d.frame == "DRIVE2_EMCY"]
    assert emcy and emcy[0].signals["error_code"] == 0x8250
    assert emu.physics.motor_torque_nm.tolist() == [0.0] * 4
    # fault reset brings it back to SWITCH ON DISABLED
    client.drive(2, Controlword.FAULT_RESET, 0.0)
    got = client.sync(["DRIVE2_TPDO1"])
    assert got["DRIVE2_TPDO1"].signals["statusword"] & 0x4F == 0x40
    emcy = [
        (d.signals["error_code"], d.signals["error_register"])
        for d in client.received
        if d.frame == "DRIVE2_EMCY"
    ]
    assert emcy == [(0x8250, 0x11), (0x0000, 0x00)]  # RPDO timeout (communication), then error reset


def test_injected_fault_sends_emcy(bench):
    emu, client = bench
    enable_drives(client)
    emu.drives[0].fault(0x2310)  # continuous over-current, as the service's fault script injects it
    got = client.sync(["DRIVE1_TPDO1", "DRIVE1_EMCY"])
    assert got["DRIVE1_EMCY"].signals["error_code"] == 0x2310
    assert got["DRIVE1_EMCY"].signals["error_register"] == 0x03  # generic + current
    assert got["DRIVE1_TPDO1"].signals["statusword"] & 0x4F == 0x08


def test_cylinder_moves_at_the_velocity_limit_and_stops_at_the_stroke(bench):
    emu, client = bench
    short = dataclasses.replace(PARAMS.leg, stroke_max_m=0.06)
    params = dataclasses.replace(PARAMS, leg=short)
    emu2 = Emulator(
        emu.cfg, params, emu.scenario, emu.buses, EmulatorConfig(clock="lockstep", start="rest"), plant=IDEAL
    )
    client.pump = lambda: emu2.poll(0.0)
    client.nmt("start")
    tp = [f"LEG1_CYL{c}_TPDO1" for c in range(1, 7)]
    for cw in (Controlword.SHUTDOWN, Controlword.ENABLE_OPERATION):
        for c in range(1, 7):
            client.cylinder(1, c, cw, 0.0)
        client.sync(tp)
    pos = []
    for _ in range(25):
        for c in range(1, 7):
            client.cylinder(1, c, Controlword.ENABLE_OPERATION, 0.2)  # beyond the 0.06 m stroke
        got = client.sync(tp)
        pos.append([got[n].signals["position_m"] for n in tp])
    pos = np.array(pos)
    v = np.diff(pos[:10, 0]) / 0.02
    assert np.allclose(v, params.leg.cylinder_speed_max_mps, atol=1e-4)  # 0.2 m/s, 1 um resolution
    assert np.allclose(pos[-1], 0.06, atol=1e-6)  # stopped at the stroke limit
    sw = got[tp[0]].signals["statusword"]
    assert sw & (1 << 11) and sw & (1 << 10)  # internal limit active, target (clamped) reached
    assert emu2.physics.leg_poses[0].height_m > 0.05  # the leg lowered the wheel: body raised


def test_inspvacmp_reports_the_plant_pose(bench):
    emu, client = bench
    enable_drives(client)
    for _ in range(20):
        for w in range(1, 5):
            client.drive(w, Controlword.ENABLE_OPERATION, 1.0)
        client.sync(["DRIVE1_TPDO1"])
    client.collect()
    last = {d.frame: d for d in client.received}
    pva = last["INSPVACMP"].signals
    assert sum(d.frame == "INSPVACMP" for d in client.received) == 23  # 50 Hz: one per period
    assert sum(d.frame == "GNSS_POSITION_RAPID" for d in client.received) == 4  # 10 Hz: 0.1 .. 0.4 s
    sol = emu.last_ins
    origin = EnuOrigin(*emu.scenario.origin)
    e, n, u = geodetic_to_enu(pva["latitude_deg"], pva["longitude_deg"], pva["height_m"], origin)
    assert sol is not None and sol.stamp_s == pytest.approx(emu.t_s)
    x = emu.physics.state
    assert (e, n) == pytest.approx((x[0], x[1]), abs=2e-3)  # pose of the plant at the last period
    assert x[0] > 0.3
    assert pva["vel_east_mps"] == pytest.approx(x[3], abs=0.002)
    assert math.degrees(pva["azimuth_rad"]) == pytest.approx(90.0, abs=0.01)
    assert last["GNSS_COG_SOG_RAPID"].signals["sog_mps"] > 0.1


def test_bad_frames_are_counted_not_raised(bench):
    import can

    emu, client = bench
    client.send("drive", can.Message(arbitration_id=0x201, data=b"\x01", is_extended_id=False))  # short RPDO
    client.send("drive", can.Message(arbitration_id=0x555, data=b"\x00" * 8, is_extended_id=False))
    client.nmt("start")
    client.sync(["DRIVE1_TPDO1"])
    assert emu.codec.errors["bad_length"] == 1
    assert emu.codec.errors["unknown_id"] == 1
    assert emu.stats["rx_dropped"] == 2


def test_bad_emulator_config():
    with pytest.raises(EmulatorConfigError, match="clock"):
        EmulatorConfig(clock="sundial")
    with pytest.raises(EmulatorConfigError, match="unknown key"):
        EmulatorConfig.from_dict({"clok": "lockstep"})
    for key, value in (
        ("origin_lat_deg", 91.0),
        ("origin_lon_deg", "east"),
        ("origin_height_m", float("nan")),
        ("encoder_increments_per_rev", 0),
        ("auto_start", "yes"),
        ("ins_seed", 1.5),
        ("status_period_s", -1.0),
    ):
        extra = {"origin_lat_deg": 39.97, "origin_lon_deg": 116.3} if key.startswith("origin") else {}
        with pytest.raises(EmulatorConfigError, match=f"^gateway.toml: \\[emulator\\] {key}: ") as err:
            EmulatorConfig.from_dict({**extra, key: value}, "gateway.toml")
        assert (err.value.file, err.value.table, err.value.key) == ("gateway.toml", "emulator", key)
    EmulatorConfig.from_dict({"origin_lat_deg": 39.97, "origin_lon_deg": 116.3, "origin_height_m": 50})


def test_realtime_clock_follows_the_wall_clock(bench):
    emu, client = bench
    rt = Emulator(
        emu.cfg, PARAMS, emu.scenario, emu.buses, EmulatorConfig(clock="realtime", start="rest"), plant=IDEAL
    )
    client.pump = lambda: rt.poll(0.0)
    client.nmt("start")
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:
        client.collect()
    wall = time.monotonic() - t0
    assert 0.3 < rt.t_s <= wall + 0.05  # generous: the plant keeps up with the wall clock
    frames = [d.frame for d in client.received]
    assert frames.count("INSPVACMP") >= 10  # 50 Hz of plant time
    assert "DRIVE1_HEARTBEAT" in frames
    got = client.sync(["DRIVE1_TPDO1", "LEG1_CYL1_TPDO1"])  # realtime: TPDOs answer a SYNC at once
    assert got["DRIVE1_TPDO1"].signals["statusword"] & 0x4F == 0x40


def test_a_realtime_plant_that_falls_behind_skips_the_time_but_its_gnss_clock_keeps_the_wall_clocks_pace(
    bench, caplog
):
    """A stalled real-time plant skips the wall time beyond ``realtime_max_lag_s`` (the world stands still);
    the INS' GNSS time must not fall behind with the plant time: a receiver's clock never steps back against
    the host's, and a gateway would place every later solution that much too early."""
    emu, client = bench
    rt = Emulator(
        emu.cfg, PARAMS, emu.scenario, emu.buses, EmulatorConfig(clock="realtime", start="rest"), plant=IDEAL
    )
    client.pump = lambda: rt.poll(0.0)
    client.nmt("start")

    def gnss_minus_wall(duration_s: float) -> list[float]:
        """GNSS time minus arrival wall time of the INSPVACMP solutions read over ``duration_s``."""
        first = len(client.received)
        t0 = time.monotonic()
        while time.monotonic() - t0 < duration_s:
            client.collect()
        return [
            d.signals["gps_week_time_s"] - d.timestamp_s
            for d in client.received[first:]
            if d.frame == "INSPVACMP"
        ]

    before = gnss_minus_wall(0.3)
    time.sleep(0.5)  # the plant gets no CPU for half a second
    after = gnss_minus_wall(0.3)
    assert rt.stats["lag_skipped_ms"] >= 400  # it skipped the stall instead of catching up in a burst
    assert len(before) >= 5 and len(after) >= 5
    # arrival jitter is a poll or two; the plant time itself is now >= 0.4 s behind the wall clock
    assert abs(np.median(after) - np.median(before)) < 0.1, (np.median(before), np.median(after))
    # said in the log, once (at most a line a second of plant time)
    behind = [r for r in caplog.records if "behind the wall clock" in r.getMessage()]
    assert len(behind) == 1 and behind[0].levelname == "WARNING", [r.getMessage() for r in behind]


def test_pdos_only_in_nmt_operational(bench):
    emu, client = bench
    client.drive(1, Controlword.SHUTDOWN, 0.0)  # pre-operational: ignored
    with pytest.raises(TimeoutError):
        client.sync(["DRIVE1_TPDO1"], timeout_s=0.3)  # and no TPDOs
    assert emu.stats["rpdo_ignored_not_operational"] == 1
    client.nmt("start")
    got = client.sync(["DRIVE1_TPDO1"])
    assert got["DRIVE1_TPDO1"].signals["statusword"] & 0x4F == 0x40  # the ignored shutdown had no effect
    client.nmt("stop", emu.drives[0].node_id)
    for _ in range(6):
        got = client.sync(["DRIVE2_TPDO1"])
    assert "DRIVE1_TPDO1" not in got
    hb = [d.signals["state_name"] for d in client.received if d.frame == "DRIVE1_HEARTBEAT"]
    assert hb[-1] == "stopped"  # heartbeats go on in STOPPED
    client.nmt("reset_node", 0)
    boot = client.collect(["DRIVE1_HEARTBEAT", "LEG3_CYL2_HEARTBEAT"])
    assert boot["DRIVE1_HEARTBEAT"].signals["state_name"] == "boot_up"


def _lockstep_run(k: int) -> list[tuple]:
    cfg = config_from_dict(
        {
            "buses": {
                "drive": {"interface": "virtual", "channel": f"det_drive_{k}"},
                "leg": {"interface": "virtual", "channel": f"det_leg_{k}"},
            }
        }
    )
    with CanBuses(cfg) as eb, CanBuses(cfg) as cb:
        emu = Emulator(
            cfg, PARAMS, load_scenario("test4"), eb, EmulatorConfig(clock="lockstep", start="rest")
        )
        client = BenchClient(cfg, cb, pump=lambda: emu.poll(0.0))
        enable_drives(client)
        out = []
        for j in range(15):
            for w in range(1, 5):
                client.drive(w, Controlword.ENABLE_OPERATION, 1.0 + 0.5 * w + 0.1 * j)
            for c in range(1, 7):
                client.cylinder(3, c, Controlword.ENABLE_OPERATION, 0.01 * j)
            got = client.sync(["DRIVE4_TPDO2", "INSPVACMP"])
            out.append(
                (got["DRIVE4_TPDO2"].signals["wheel_speed_radps"], got["INSPVACMP"].signals["latitude_deg"])
            )
        return out


def test_lockstep_runs_are_identical():
    assert _lockstep_run(next(_channels)) == _lockstep_run(next(_channels))
