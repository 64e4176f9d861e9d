"""Traces on real SocketCAN (vcan, inside User-Mode Linux in CI).

- ``play`` reproduces the recorded inter-frame timing, as the kernel timestamps the frames on reception:
  the time between consecutive frames within GAP_TOL_P50_S (median) / GAP_TOL_P90_S (90 %) of the recorded
  one, and no drift (a frame's time since the first within OFFSET_TOL_P50_S, and OFFSET_TOL_END_S at the
  end). Stated tolerances; generous
  because the UML guest has one CPU shared with the receiving test process.
- ``decode`` reads a ``candump -l`` file (can-utils) and a ``python -m can.logger`` file recorded from the
  bus, and finds the signals that were sent.
- ``record`` on two vcan buses keeps each frame's channel and kernel receive timestamp.
"""

from __future__ import annotations

import csv
import math
import os
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from hil_gateway.can.codec import Codec
from hil_gateway.can.config import load_can_config
from hil_gateway.traces.record import TraceRecorder
from hil_gateway.traces.tracefile import read_trace

pytestmark = pytest.mark.vcan

# Stated tolerances of `play` on vcan in UML (one guest CPU shared with the receiving test, on a loaded host)
# (guest stalls of up to 130 ms were seen on a busy host: single frames are not asserted, percentiles are)
GAP_TOL_P50_S = 0.001  # median error of the time between consecutive frames, s
GAP_TOL_P90_S = 0.005  # 90th percentile of that error, s
OFFSET_TOL_P50_S = 0.005  # median error of a frame's time since the first frame, s
OFFSET_TOL_END_S = 0.010  # median of that error over the last tenth of the frames (no drift), s
HIL = [sys.executable, "-m", "hil_gateway.cli"]


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} not found: install Debian's can-utils (scripts/test does)", pytrace=False)
    return path


def _offsets() -> list[float]:
    """Offsets of a 1.5 s trace: bursts of frames 0.2 ms apart, gaps of 1..40 ms, like a 50 Hz control bus."""
    out, t = [], 0.0
    for k in range(60):
        for j in range(4):
            out.append(t + 0.0002 * j)
        t += (0.001, 0.005, 0.02, 0.04)[k % 4]
    return out


def _receive_all(bus: can.BusABC, n: int, timeout_s: float) -> list[can.Message]:
    got: list[can.Message] = []
    t_end = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < t_end:
        m = bus.recv(timeout=0.2)
        if m is not None:
            got.append(m)
    return got


@pytest.mark.parametrize("speed", [1.0, 2.0])
def test_play_reproduces_inter_frame_timing(tmp_path, vcan0, speed):
    offsets = _offsets()
    trace = tmp_path / "timing.blf"
    with TraceRecorder(trace) as rec:
        for k, dt in enumerate(offsets):
            rec.on_message_received(
                can.Message(
                    timestamp=1_765_000_000.0 + dt,
                    arbitration_id=0x181 + (k % 4),
                    data=k.to_bytes(2, "little"),
                    is_extended_id=False,
                    channel="can0",
                )
            )
    with can.Bus(interface="socketcan", channel=vcan0) as rx:
        proc = subprocess.Popen(
            [
                *HIL,
                "play",
                str(trace),
                "--channel",
                f"socketcan:{vcan0}",
                "--speed",
                str(speed),
                "--progress",
                "never",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        got = _receive_all(rx, len(offsets), timeout_s=30.0)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert [int.from_bytes(m.data, "little") for m in got] == list(range(len(offsets)))
    t = np.asarray([m.timestamp for m in got]) - got[0].timestamp
    want = np.asarray(offsets) / speed
    gap_err = np.abs(np.diff(t) - np.diff(want))
    offset_err = np.abs(t - want)
    print(
        f"speed {speed}: inter-frame gap error p50 {np.percentile(gap_err, 50) * 1e3:.3f} ms, "
        f"p90 {np.percentile(gap_err, 90) * 1e3:.3f} ms, max {gap_err.max() * 1e3:.3f} ms; offset from the "
        f"first frame p50 {np.percentile(offset_err, 50) * 1e3:.3f} ms, max {offset_err.max() * 1e3:.3f} ms"
    )
    assert np.percentile(gap_err, 50) <= GAP_TOL_P50_S
    assert np.percentile(gap_err, 90) <= GAP_TOL_P90_S
    assert np.percentile(offset_err, 50) <= OFFSET_TOL_P50_S
    # absolute deadlines: lateness never accumulates, the last tenth of the trace is still on time
    assert np.median(offset_err[-len(offset_err) // 10 :]) <= OFFSET_TOL_END_S


def _send_run(bus: can.BusABC, codec: Codec, n_cycles: int) -> list[tuple[str, str, dict]]:
    """Send a few control cycles of drive-bus frames (incl. INSPVACMP fast packets); return what was sent."""
    sent = []
    for k in range(n_cycles):
        bus.send(codec.encode_sync())
        for w in range(1, 5):
            torque = 1.5 * math.sin(k + w)
            bus.send(codec.encode_drive_command(codec.drive_node(w), 0x0F, torque))
            sent.append((f"drive{w}", "drive_command", {"torque_nm": torque}))
            speed = 3.0 + 0.5 * w - 0.1 * k
            bus.send(codec.encode_drive_motion(codec.drive_node(w), speed, 0.0))
            sent.append((f"drive{w}", "drive_motion", {"wheel_speed_radps": speed}))
        pva = dict(
            gps_week_time_s=1000.0 + 0.02 * k,
            latitude_deg=39.97 + 1e-6 * k,
            longitude_deg=116.316,
            height_m=48.0,
            vel_north_mps=0.7,
            vel_east_mps=0.1 * k,
            vel_up_mps=0.0,
            roll_rad=0.0,
            pitch_rad=0.0,
            azimuth_rad=1.0,
            azimuth_rate_radps=0.02,
        )
        for piece in codec.encode_ins_pva(**pva):
            bus.send(piece)
        sent.append(
            ("ins", "ins_pva", {"latitude_deg": pva["latitude_deg"], "vel_east_mps": pva["vel_east_mps"]})
        )
        time.sleep(0.005)
    return sent


def _decoded(csv_path: Path) -> list[tuple[str, str, dict[str, float]]]:
    msgs: dict[tuple[str, str, str], dict[str, float]] = {}
    order = []
    for r in csv.DictReader(open(csv_path, newline="")):
        key = (r["timestamp_s"], r["device"], r["kind"])
        if key not in msgs:
            msgs[key] = {}
            order.append(key)
        if r["signal"] and r["kind"] != "sync":
            try:
                msgs[key][r["signal"]] = float(r["value"])
            except ValueError:
                pass
    return [(k[1], k[2], msgs[k]) for k in order if k[2] != "sync"]


def _assert_same(sent, decoded) -> None:
    assert len(decoded) == len(sent)
    tol = {"torque_nm": 0.0026, "wheel_speed_radps": 1e-4, "latitude_deg": 1e-9, "vel_east_mps": 0.0011}
    for (dev, kind, sig), (d_dev, d_kind, d_sig) in zip(sent, decoded, strict=True):
        assert (dev, kind) == (d_dev, d_kind)
        for name, value in sig.items():
            assert abs(d_sig[name] - value) <= tol[name], (dev, kind, name, value, d_sig[name])


def test_decode_reads_candump_l_and_can_logger_files(tmp_path, vcan0):
    cfg = load_can_config()
    codec = Codec(cfg)
    dump_dir = tmp_path / "candump"
    dump_dir.mkdir()
    candump = subprocess.Popen([_tool("candump"), "-l", vcan0], cwd=dump_dir, stderr=subprocess.PIPE)
    logger_file = tmp_path / "can_logger.log"
    logger = subprocess.Popen(
        [sys.executable, "-u", "-m", "can.logger", "-i", "socketcan", "-c", vcan0, "-f", str(logger_file)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # can.logger prints "Connected to ..." once its socket is bound: frames sent later wait in the socket
        # (a fixed sleep lost the first frames when its imports took longer, in a slow User-Mode Linux)
        ready, _, _ = select.select([logger.stdout], [], [], 120.0)
        assert ready and logger.stdout.readline().startswith("Connected to"), logger.poll()
        time.sleep(2.0)  # candump gives no sign that it is up: a C program, up well within this
        with can.Bus(interface="socketcan", channel=vcan0) as tx:
            sent = _send_run(tx, codec, n_cycles=8)
        time.sleep(2.0)  # both have read every frame before SIGINT stops them
    finally:
        for p in (candump, logger):
            p.send_signal(signal.SIGINT)
        candump.wait(timeout=10)
        logger.wait(timeout=20)
    files = list(dump_dir.glob("candump-*.log"))
    assert len(files) == 1, os.listdir(dump_dir)
    first = files[0].read_text().splitlines()[0]
    assert first.startswith("(") and f") {vcan0} " in first  # the candump -l format, written by can-utils
    for trace in (files[0], logger_file):
        out = tmp_path / f"{trace.stem}.csv"
        proc = subprocess.run(
            [*HIL, "decode", str(trace), "-o", str(out), "--progress", "never", "--strict"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 0, proc.stdout + proc.stderr
        _assert_same(sent, _decoded(out))


def test_record_two_vcan_buses_with_kernel_timestamps(tmp_path, vcan0, vcan1):
    out = tmp_path / "two.blf"
    rec = subprocess.Popen(
        [*HIL, "record", "--channel", vcan0, "--channel", f"socketcan:{vcan1}", "-o", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # until the recorder says it is recording (its sockets are bound then; a fixed sleep was too short
        # for its start-up in User-Mode Linux once)
        line = rec.stderr.readline()
        while line.startswith("record: warning:"):  # the unnamed channels' bus-map warnings come first
            line = rec.stderr.readline()
        assert line.startswith("recording "), line
        t_send = []
        with (
            can.Bus(interface="socketcan", channel=vcan0) as b0,
            can.Bus(interface="socketcan", channel=vcan1) as b1,
        ):
            for k in range(20):
                t_send.append(time.time())
                b0.send(can.Message(arbitration_id=0x181, data=[k], is_extended_id=False))
                b1.send(can.Message(arbitration_id=0x191, data=[k], is_extended_id=False))
                time.sleep(0.01)
        time.sleep(0.5)
    finally:
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=20)
    assert rec.returncode == 0, err
    back = list(read_trace(out))
    on0 = [m for m in back if m.channel == 0]
    on1 = [m for m in back if m.channel == 1]
    assert [m.data[0] for m in on0] == list(range(20)) and {m.arbitration_id for m in on0} == {0x181}
    assert [m.data[0] for m in on1] == list(range(20)) and {m.arbitration_id for m in on1} == {0x191}
    # kernel receive timestamps: on the wall clock, right after each send
    for m, t in zip(on0, t_send, strict=True):
        assert 0.0 <= m.timestamp - t < 0.5
