"""The plant emulator as a separate process on real SocketCAN (vcan0 drives + INS, vcan1 cylinders),
driven by the bench client (plain python-can + the codec, not the gateway), lockstep clock."""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil_gateway.can.buses import CanBuses, with_interface
from hil_gateway.can.cia402 import Controlword
from hil_gateway.can.config import load_can_config
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.geodesy import EnuOrigin, geodetic_to_enu
from hil_gateway.world.scenario import load_scenario
from plant_emulator.bench import BenchClient, model_prediction
from plant_emulator.ins import DEFAULT_GPS_EPOCH_S, SECONDS_PER_WEEK

pytestmark = pytest.mark.vcan

BIN = Path(sys.executable).parent
PARAMS = load_robot_params()
ALL_NODES = [f"DRIVE{i}_HEARTBEAT" for i in range(1, 5)] + [
    f"LEG{leg}_CYL{c}_HEARTBEAT" for leg in range(1, 5) for c in range(1, 7)
]
DRIVE_TPDOS = [f"DRIVE{i}_TPDO{k}" for i in range(1, 5) for k in (1, 2)]


class Running:
    """An emulator subprocess plus a bench client on its buses."""

    def __init__(self, vcan0: str, vcan1: str, tmp: Path, *extra: str) -> None:
        self.cfg = with_interface(load_can_config(), "socketcan", vcan0, leg_channel=vcan1, prefix=None)
        self.buses = CanBuses(self.cfg)  # open before the emulator starts: catch its boot-up messages
        self.client = BenchClient(self.cfg, self.buses)
        self.summary = tmp / "summary.json"
        cmd = [str(BIN / "plant-emulator"), "run", "--scenario", "test4", "--bus", "socketcan"]
        cmd += ["--channel", vcan0, "--leg-channel", vcan1, "--clock", "lockstep", "--start", "rest"]
        cmd += ["--plant", "ideal", "--summary", str(self.summary), *extra]  # compared with the model
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.client.collect(ALL_NODES, timeout_s=60.0)
        first = {}
        for d in self.client.received:
            first.setdefault(d.frame, d.signals.get("state_name"))
        assert all(first[n] == "boot_up" for n in ALL_NODES)  # every node's first frame: its boot-up

    def stop(self) -> dict:
        """SIGTERM the emulator and return its JSON summary."""
        self.buses.shutdown()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        out, err = self.proc.communicate(timeout=20)
        assert self.proc.returncode == 0, err
        return json.loads(self.summary.read_text())


@pytest.fixture
def emu(vcan0: str, vcan1: str, tmp_path: Path):
    r = Running(vcan0, vcan1, tmp_path)
    yield r
    if r.proc.poll() is None:
        r.buses.shutdown()
        r.proc.kill()
        r.proc.communicate()


def enable_drives(client: BenchClient) -> None:
    assert client.enable_drives() == [[0x21] * 4, [0x23] * 4, [0x27] * 4]


def test_drive_state_machine_torque_velocity_and_ins_pose(emu: Running) -> None:
    c = emu.client
    enable_drives(c)
    speeds, torques = [], []
    for _ in range(25):
        for w in range(1, 5):
            c.drive(w, Controlword.ENABLE_OPERATION, 2.0)
        got = c.sync(DRIVE_TPDOS)
        speeds.append(got["DRIVE1_TPDO2"].signals["wheel_speed_radps"])
        torques.append(got["DRIVE4_TPDO1"].signals["torque_nm"])
    pred = model_prediction(PARAMS, load_scenario("test4").initial_state, 25, 2.0)
    assert torques[-1] == pytest.approx(2.0, abs=0.005)
    assert speeds[-1] > 5.0 and np.all(np.diff(speeds) > 0)
    assert np.allclose(speeds, [w for w, _ in pred], rtol=0.01, atol=0.01)
    # INSPVACMP: the last one went out at the last period (before its TPDOs, same wire)
    pva = [d for d in c.received if d.frame == "INSPVACMP"][-1].signals
    sow0 = DEFAULT_GPS_EPOCH_S % SECONDS_PER_WEEK
    t_msg = pva["gps_week_time_s"] - sow0
    assert t_msg == pytest.approx(28 * 0.02, abs=1e-3)
    lat, lon, h = load_scenario("test4").origin
    e, n, _ = geodetic_to_enu(
        pva["latitude_deg"], pva["longitude_deg"], pva["height_m"], EnuOrigin(lat, lon, h)
    )
    x_pred = pred[-1][1]
    assert (e, n) == pytest.approx((x_pred[0], x_pred[1]), abs=5e-3)
    assert pva["vel_east_mps"] == pytest.approx(x_pred[3], abs=0.004)
    assert math.degrees(pva["azimuth_rad"]) == pytest.approx(90.0, abs=0.02)
    summary = emu.stop()
    assert (e, n) == pytest.approx(tuple(summary["state"][:2]), abs=2e-3)  # the pose the plant reports
    assert summary["t_s"] == pytest.approx(28 * 0.02)


def test_rpdo_timeout_faults_the_drive_and_torque_drops_to_zero(emu: Running) -> None:
    c = emu.client
    enable_drives(c)
    for _ in range(5):
        for w in range(1, 5):
            c.drive(w, Controlword.ENABLE_OPERATION, 3.0)
        got = c.sync(DRIVE_TPDOS)
    assert got["DRIVE3_TPDO1"].signals["torque_nm"] == pytest.approx(3.0, abs=0.005)
    seen = []
    for _ in range(8):  # SYNCs go on, RPDOs stop; the timeout is 100 ms = 5 periods
        got = c.sync(DRIVE_TPDOS)
        seen.append(
            (got["DRIVE3_TPDO1"].signals["statusword"] & 0x4F, got["DRIVE3_TPDO1"].signals["torque_nm"])
        )
    assert seen[0] == (0x07, pytest.approx(3.0, abs=0.005))
    assert seen[-1] == (0x08, 0.0)
    emcy = [d.signals["error_code"] for d in c.received if d.frame == "DRIVE3_EMCY"]
    assert emcy == [0x8250]
    summary = emu.stop()
    assert summary["stats"]["rpdo_timeout:drive"] == 4


def test_cylinder_moves_at_the_velocity_limit_and_stops_at_the_stroke(emu: Running) -> None:
    c = emu.client
    c.nmt("start")
    tp = [f"LEG2_CYL{k}_TPDO1" for k in range(1, 7)]
    for cw in (Controlword.SHUTDOWN, Controlword.ENABLE_OPERATION):
        for k in range(1, 7):
            c.cylinder(2, k, cw, 0.0)
        c.sync(tp)
    vmax = PARAMS.leg.cylinder_speed_max_mps
    stroke = PARAMS.leg.stroke_max_m
    n = math.ceil(stroke / vmax / 0.02) + 5
    pos = []
    t0 = time.monotonic()
    for _ in range(n):
        for k in range(1, 7):
            c.cylinder(2, k, Controlword.ENABLE_OPERATION, stroke + 0.2)  # beyond the stroke
        got = c.sync(tp)
        pos.append([got[name].signals["position_m"] for name in tp])
    wall = time.monotonic() - t0
    pos = np.array(pos)
    v = np.diff(pos[: n - 10, 0]) / 0.02
    assert np.allclose(v, vmax, atol=1e-4)
    assert np.allclose(pos[-1], stroke, atol=1e-6)
    sw = got[tp[0]].signals["statusword"]
    assert sw & 0x6F == 0x27 and sw & (1 << 11) and sw & (1 << 10)
    summary = emu.stop()
    assert summary["leg_binds"] == 0
    cpu = summary["cpu_s"]
    print(
        f"{n} lockstep periods ({n * 0.02:.2f} s plant time) in {wall:.2f} s wall; emulator CPU {cpu:.2f} s"
    )


def test_candump_log_decodes_with_cantools_and_our_dbc(vcan0: str, vcan1: str, tmp_path: Path) -> None:
    dump = subprocess.Popen(["candump", "-l", vcan0, vcan1], cwd=tmp_path, stderr=subprocess.PIPE)
    time.sleep(0.3)  # candump gives no sign that it listens
    r = Running(vcan0, vcan1, tmp_path)
    try:
        enable_drives(r.client)
        for _ in range(10):
            for w in range(1, 5):
                r.client.drive(w, Controlword.ENABLE_OPERATION, 1.5)
            got = r.client.sync(DRIVE_TPDOS)
        r.stop()
    finally:
        time.sleep(0.2)
        dump.send_signal(signal.SIGINT)
        dump.wait(10)
    logs = list(tmp_path.glob("candump-*.log"))
    assert len(logs) == 1
    lines = logs[0].read_text().splitlines()
    dbc_dir = Path(__file__).resolve().parents[2] / "dbc"
    decoded = {}
    for chan, dbc in ((vcan0, "drive_bus.dbc"), (vcan1, "leg_bus.dbc")):
        part = "\n".join(ln for ln in lines if f" {chan} " in ln) + "\n"
        res = subprocess.run(
            [str(BIN / "cantools"), "decode", "--single-line", str(dbc_dir / dbc)],
            input=part,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert res.returncode == 0, res.stderr
        decoded[chan] = res.stdout.splitlines()
    drive = decoded[vcan0]
    assert any("DRIVE1_HEARTBEAT(NMTState: boot_up)" in ln for ln in drive)
    assert any("DRIVE2_HEARTBEAT(NMTState: operational)" in ln for ln in drive)
    assert any("GNSS_POSITION_RAPID(Latitude: 39.97" in ln for ln in drive)
    # the last TPDO1 of drive 1 as cantools shows it: enabled, 1.5 N m = 300 per mille of 5 N m rated
    tpdo1 = [ln for ln in drive if "DRIVE1_TPDO1(" in ln][-1]
    sw = got["DRIVE1_TPDO1"].signals["statusword"]
    assert ("SW_OperationEnabled: operation_enabled" in tpdo1) == bool(sw & 0x04)  # the CiA 402 bits by name
    assert ("SW_QuickStop: quick_stop_not_active" in tpdo1) == bool(sw & 0x20)
    assert "SW_Fault: no_fault" in tpdo1
    assert "TorqueActual: 300 permille" in tpdo1
    # every frame decodes, the INSPVACMP fast-packet pieces too (INSPVACMP_FP, multiplexed by frame index)
    undecoded = [ln for ln in drive if "::" not in ln or "(" not in ln.split("::", 1)[1]]
    assert not undecoded, undecoded[:5]
    assert any("INSPVACMP_FP(FrameIndex: 0" in ln and "TotalLength: 34" in ln for ln in drive)
    assert len(drive) == len(lines) - sum(f" {vcan1} " in ln for ln in lines)
    leg = decoded[vcan1]
    assert any("LEG4_CYL6_HEARTBEAT(NMTState: operational)" in ln for ln in leg)
    assert leg and all(re.search(r":: (LEG\d_CYL\d_\w+|NMT|SYNC)\(", ln) for ln in leg), leg[:5]


def test_realtime_clock_runs_the_plant_without_syncs(vcan0: str, vcan1: str, tmp_path: Path) -> None:
    r = Running(vcan0, vcan1, tmp_path, "--clock", "realtime", "--auto-start")  # the last --clock wins
    t0 = time.monotonic()
    r.client.collect(timeout_s=1.0)  # no SYNC: in realtime the plant runs on the wall clock anyway
    try:
        got = r.client.sync(["DRIVE1_TPDO1", "LEG1_CYL1_TPDO1"], timeout_s=2.0)  # TPDOs answer a SYNC
    finally:
        wall = time.monotonic() - t0
        summary = r.stop()
        print(summary)
    assert got["DRIVE1_TPDO1"].signals["statusword"] & 0x4F == 0x40  # operational, switch on disabled
    pva = [d for d in r.client.received if d.frame == "INSPVACMP"]
    t_last = pva[-1].signals["gps_week_time_s"] - DEFAULT_GPS_EPOCH_S % SECONDS_PER_WEEK
    assert t_last > 0.3  # plant time moved without SYNCs (very generous: about 1 s on an idle machine)
    assert abs(len(pva) - round(t_last * 50)) <= 1  # 50 Hz of plant time
    hb = [d for d in r.client.received if d.frame == "DRIVE1_HEARTBEAT"]
    assert abs(len(hb) - 1 - (math.floor(t_last * 10) + 1)) <= 1  # boot-up + 10 Hz
    assert summary["t_s"] <= wall + 0.5
    lag_ms = summary["max_lag_s"] * 1e3
    print(f"realtime: plant {summary['t_s']:.2f} s in {wall:.2f} s wall, max lag {lag_ms:.1f} ms")
