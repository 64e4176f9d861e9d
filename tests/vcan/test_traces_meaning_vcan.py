"""Traces that carry their meaning, on real SocketCAN (vcan in User-Mode Linux): issue 12, items 1 and 2.

- A ``hil-gateway demo --bus socketcan`` trace decodes with 0 unknown ids through the bus map it keeps
  (drive and leg share vcan0); decoded with a wrong mapping it warns and exits 1; replay-check uses the map.
- Its direction flags are the gateway's: T for the frames the gateway sends, R for the rest.
- Every status frame in it passes the third-party AUTOSAR E2E profile 1 check (autosar-e2e).
- ``cantools decode`` of the trace (candump -l format) with the DBC files: no frame fails; the INSPVACMP
  pieces reassembled from what cantools decoded give the payload that drive_bus_reassembled.dbc decodes,
  equal to what ``hil-gateway decode`` shows.
- ``record`` counts the frames the kernel dropped (SO_RXQ_OVFL) while the recorder was starved, and fails.
- ``play`` against ``canplayer`` on a demo trace: offsets measured and printed (no timing assert).
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from hil_gateway.can.config import load_can_config
from hil_gateway.traces.busmap import gateway_sent_ids, read_bus_map
from hil_gateway.traces.tracefile import read_trace

pytestmark = pytest.mark.vcan

ROOT = Path(__file__).resolve().parents[2]
DBC = ROOT / "dbc"
HIL = [sys.executable, "-m", "hil_gateway.cli"]
CANTOOLS = str(Path(sys.executable).parent / "cantools")


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} not found: install Debian's can-utils (scripts/test does)", pytrace=False)
    return path


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory) -> Path:
    """One 3 s socketcan demo run on vcan0 (gateway and plant in two processes, lockstep)."""
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("vcan0 missing")
    out = tmp_path_factory.mktemp("demo")
    run = subprocess.run(
        [*HIL, "demo", "--bus", "socketcan", "--channel", "vcan0", "--duration-s", "3", "--out", str(out)]
        + ["--no-plots"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert (out / "can_trace.log").is_file(), run.stdout + run.stderr
    return out


def _decode(trace: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*HIL, "decode", str(trace), "--progress", "never", *extra],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_demo_trace_decodes_with_no_unknown_id_and_a_wrong_mapping_fails(demo_dir):
    trace = demo_dir / "can_trace.log"
    bus_map = read_bus_map(trace)
    assert bus_map is not None and [w.buses for w in bus_map.wires] == [("drive", "leg")]
    assert bus_map.wires[0].channel == "vcan0" and "leg_bus.dbc" in bus_map.wires[0].dbc
    run = _decode(trace, "-o", str(demo_dir / "signals.csv"))
    assert run.returncode == 0, run.stdout + run.stderr
    frames, decoded, pieces, bad = (
        int(x)
        for x in re.search(
            r"(\d+) frames: (\d+) messages decoded, (\d+) fast-packet pieces, (\d+) bad", run.stdout
        ).groups()
    )
    assert bad == 0 and frames == decoded + pieces > 5000
    assert "unknown_id" not in run.stdout and "warning" not in run.stderr
    for kind in ("cylinder_status", "drive_status", "ins_pva", "gateway_status"):
        assert re.search(rf"{kind}\s+[1-9]\d*", run.stdout), kind
    # the same trace decoded the way it was before the bus map (vcan0 guessed as the drive bus alone)
    wrong = _decode(trace, "--no-bus-map")
    assert wrong.returncode == 1
    assert "do not fit the bus mapping" in wrong.stderr and "unknown_id" in wrong.stdout
    share = float(re.search(r"\(([\d.]+) %\) do not fit", wrong.stderr).group(1))
    assert share > 50.0  # the 24 cylinders' frames
    # vcan0 said to be the leg bus alone (without the map, which knows it carries both)
    assert _decode(trace, "--no-bus-map", "--channel-map", "vcan0=leg").returncode == 1
    # with the map, naming vcan0 either bus decodes everything: the two share the wire
    assert _decode(trace, "--channel-map", "vcan0=leg").returncode == 0
    # a threshold above the share: still warned, exit 0
    lenient = _decode(trace, "--no-bus-map", "--max-unknown-percent", "99")
    assert lenient.returncode == 0 and "do not fit the bus mapping" in lenient.stderr


def test_replay_check_reads_the_bus_map_of_a_socketcan_demo(demo_dir):
    run = subprocess.run(
        [*HIL, "replay-check", str(demo_dir / "can_trace.log"), "--progress", "never"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "match the recorded ones" in run.stdout and "leg4.cyl6.position_m" in run.stdout


def test_demo_trace_direction_flags_are_the_gateways(demo_dir):
    sent_ids = gateway_sent_ids(load_can_config())
    frames = list(read_trace(demo_dir / "can_trace.log"))
    tx = [m for m in frames if not m.is_rx]
    rx = [m for m in frames if m.is_rx]
    assert tx and rx
    assert all(not m.is_extended_id and m.arbitration_id in sent_ids for m in tx)
    assert not any(not m.is_extended_id and m.arbitration_id in sent_ids for m in rx)
    assert {m.arbitration_id for m in rx} >= {0x181, 0x1A6, 0x701}  # drive and cylinder feedback, heartbeat


def test_demo_status_frames_pass_the_autosar_e2e_profile1_check(demo_dir):
    from e2e import p01

    cfg = load_can_config()
    status = [
        bytearray(m.data)
        for m in read_trace(demo_dir / "can_trace.log")
        if not m.is_extended_id and m.arbitration_id == cfg.gateway.status_id
    ]
    assert len(status) > 100
    accepted = sum(p01.e2e_p01_check(d, cfg.gateway.status_data_id, length=8) for d in status)
    print(f"autosar-e2e profile 1 check: {accepted} of {len(status)} recorded status frames accepted")
    assert accepted == len(status)


def _cantools_decode(dbc: str, trace: Path) -> list[str]:
    with open(trace) as f:
        run = subprocess.run(
            [CANTOOLS, "decode", "--single-line", str(DBC / dbc)], stdin=f, capture_output=True, text=True
        )
    assert run.returncode == 0, run.stderr
    return run.stdout.splitlines()


def test_cantools_decodes_every_classic_frame_and_the_reassembled_inspvacmp(demo_dir):
    trace = demo_dir / "can_trace.log"
    n_frames = sum(1 for _ in open(trace))
    by_dbc = {dbc: _cantools_decode(dbc, trace) for dbc in ("drive_bus.dbc", "leg_bus.dbc")}
    decoded_by = [0] * n_frames
    for lines in by_dbc.values():
        assert len(lines) == n_frames
        for k, line in enumerate(lines):
            result = line.split(" :: ", 1)[1]
            if re.match(r"[A-Z0-9_]+\(", result):
                decoded_by[k] += 1
            else:  # a frame of the other bus of this wire; never a decode error of a known frame
                assert result.startswith("Unknown frame id"), line
    failures = sum(1 for n in decoded_by if n == 0)
    print(
        f"cantools decode: {n_frames} classic frames, {failures} not decoded by drive_bus.dbc or leg_bus.dbc"
    )
    assert failures == 0
    # reassemble INSPVACMP from the pieces as cantools decoded them
    wire = cantools.database.load_file(DBC / "drive_bus.dbc")
    payload = cantools.database.load_file(DBC / "drive_bus_reassembled.dbc").get_message_by_name("INSPVACMP")
    pieces_id = wire.get_message_by_name("INSPVACMP_FP").frame_id
    parts: dict[int, bytes] = {}
    latitudes = []
    for m in read_trace(trace):
        if not (m.is_extended_id and m.arbitration_id == pieces_id):
            continue
        d = wire.decode_message(m.arbitration_id, bytes(m.data))
        if d["FrameIndex"] == 0:
            parts = {}
        for name, value in d.items():
            if name.startswith("PayloadBytes"):
                lo, hi = (int(x) for x in name.removeprefix("PayloadBytes").split("_"))
                parts[lo] = int(value).to_bytes(hi - lo + 1, "little")
        if sum(len(p) for p in parts.values()) == payload.length:
            sig = payload.decode(b"".join(parts[k] for k in sorted(parts)))
            assert sig["INSStatus"] == "INS_SOLUTION_GOOD"
            latitudes.append(sig["Latitude"])
            parts = {}
    rows = list(csv.DictReader(open(demo_dir / "signals.csv", newline="")))
    ours = [float(r["value"]) for r in rows if r["kind"] == "ins_pva" and r["signal"] == "latitude_deg"]
    assert len(latitudes) == len(ours) > 100
    assert np.allclose(latitudes, ours, atol=1e-9, rtol=0)


def _record(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*HIL, "record", "--channel", "drive=socketcan:vcan0", "-o", str(out), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_socket(proc: subprocess.Popen) -> None:
    """Until the recorder says it is recording (it prints that once its sockets are bound)."""
    line = proc.stderr.readline()
    assert line.startswith("recording "), line + proc.communicate()[1]


def test_record_counts_kernel_drops_of_a_starved_recorder(tmp_path, vcan0):
    out = tmp_path / "drops.log"
    rec = _record(out, "--rcvbuf", "4096")
    n_send, sent = 3000, 0
    try:
        _wait_for_socket(rec)
        with can.Bus(interface="socketcan", channel=vcan0) as tx:
            tx.send(can.Message(arbitration_id=0x181, data=[0, 0, 0, 0], is_extended_id=False))
            sent += 1
            time.sleep(0.5)
            os.kill(rec.pid, signal.SIGSTOP)  # the recorder gets no CPU: its socket queue overflows
            try:
                for k in range(n_send):
                    try:
                        tx.send(
                            can.Message(
                                arbitration_id=0x181, data=k.to_bytes(4, "little"), is_extended_id=False
                            ),
                            timeout=1.0,
                        )
                        sent += 1
                    except can.CanError:
                        time.sleep(0.001)
            finally:
                os.kill(rec.pid, signal.SIGCONT)
        time.sleep(1.0)
    finally:
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=30)
    m = re.search(r"recorded (\d+) frames .*kernel dropped (\d+) frames \(SO_RXQ_OVFL\)", err)
    assert m, err
    recorded, dropped = int(m.group(1)), int(m.group(2))
    print(f"record: sent {sent}, recorded {recorded}, kernel dropped {dropped}")
    assert rec.returncode == 1 and "the trace is incomplete" in err
    assert dropped > 0 and recorded + dropped == sent
    assert len(list(read_trace(out))) == recorded
    assert read_bus_map(out).dropped == dropped


def test_record_accounts_for_every_frame_under_cpu_load(tmp_path, vcan0):
    """A flood of frames while two busy processes share the guest's one CPU with the recorder: every frame
    sent is either in the trace or counted as dropped by the kernel."""
    out = tmp_path / "load.log"
    rec = _record(out, "--rcvbuf", "16384")
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    sent = 0
    try:
        _wait_for_socket(rec)
        with can.Bus(interface="socketcan", channel=vcan0) as tx:
            for k in range(20000):
                try:
                    tx.send(
                        can.Message(arbitration_id=0x281, data=k.to_bytes(8, "little"), is_extended_id=False)
                    )
                    sent += 1
                except can.CanError:
                    pass
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    time.sleep(1.0)
    rec.send_signal(signal.SIGINT)
    _, err = rec.communicate(timeout=60)
    m = re.search(r"recorded (\d+) frames .*kernel dropped (\d+) frames", err)
    assert m, err
    recorded, dropped = int(m.group(1)), int(m.group(2))
    print(f"record under CPU load: sent {sent}, recorded {recorded}, kernel dropped {dropped}")
    assert recorded + dropped == sent
    assert rec.returncode == (1 if dropped else 0)
    kept = [int.from_bytes(m.data, "little") for m in read_trace(out)]
    assert kept == sorted(kept) and len(kept) == recorded


def test_record_counts_no_drop_when_it_keeps_up(tmp_path, vcan0):
    out = tmp_path / "fine.blf"
    rec = _record(out)
    try:
        _wait_for_socket(rec)
        with can.Bus(interface="socketcan", channel=vcan0) as tx:
            for k in range(200):
                tx.send(can.Message(arbitration_id=0x211, data=[k % 256] * 6, is_extended_id=False))
                time.sleep(0.001)
        time.sleep(0.5)
    finally:
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=30)
    assert rec.returncode == 0, err
    assert "kernel dropped 0 frames" in err
    back = list(read_trace(out))
    assert len(back) == 200 and {m.channel for m in back} == {0}
    bus_map = read_bus_map(out)
    assert bus_map.dropped == 0 and bus_map.wires[0].buses == ("drive",) and bus_map.wires[0].channel == 0


def _received(rx_log: Path) -> list[tuple[float, str]]:
    """(kernel receive time, ``ID#DATA``) of each frame in a candump -l file."""
    out = []
    for line in open(rx_log):
        if line.startswith("("):
            stamp, _dev, frame = line.split()[:3]
            out.append((float(stamp[1:-1]), frame))
    return out


def _match(
    recorded: list[tuple[float, str]], received: list[tuple[float, str]]
) -> tuple[np.ndarray, np.ndarray]:
    """Recorded and received times of the frames that arrived, paired in order (a lost frame is skipped)."""
    want, got, k = [], [], 0
    for t, frame in received:
        while k < len(recorded) and recorded[k][1] != frame:
            k += 1
        if k == len(recorded):
            break
        want.append(recorded[k][0])
        got.append(t)
        k += 1
    return np.asarray(want), np.asarray(got)


def _receive_with_candump(cmd: list[str], rx_dir: Path) -> list[tuple[float, str]]:
    rx_dir.mkdir()
    dump = subprocess.Popen(
        [_tool("candump"), "-l", "-r", "8000000", "vcan1"], cwd=rx_dir, stderr=subprocess.PIPE
    )
    try:
        time.sleep(1.0)
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stdout + run.stderr
        time.sleep(0.5)
    finally:
        dump.send_signal(signal.SIGINT)
        dump.wait(timeout=10)
    (log,) = rx_dir.glob("candump-*.log")
    return _received(log)


def test_play_timing_against_canplayer(demo_dir, tmp_path, vcan1):
    """Both players put the demo trace (one 3 s run: bursts of ~75 frames every 20 ms) on vcan1; candump
    stamps what arrives. Reported: |offset error| p50/p99 of each frame's time since the first, and the
    stretch of the whole trace. Measured, not asserted (one guest CPU shared with the receiver)."""
    trace = demo_dir / "can_trace.log"
    recorded = [
        (
            m.timestamp,
            f"{m.arbitration_id:{'08X' if m.is_extended_id else '03X'}}#{bytes(m.data).hex().upper()}",
        )
        for m in read_trace(trace)
    ]
    n = len(recorded)
    results = {}
    players = {
        "canplayer": [_tool("canplayer"), "-I", str(trace), "vcan1=vcan0"],
        "hil-gateway play": [*HIL, "play", str(trace), "--channel", "socketcan:vcan1", "--progress", "never"],
    }
    for name, cmd in players.items():
        received = _receive_with_candump(cmd, tmp_path / name.replace(" ", "_"))
        want, got = _match(recorded, received)
        assert len(got) > 0.9 * n, (name, len(got), n)
        err = np.abs((got - got[0]) - (want - want[0]))
        results[name] = {
            "frames": n,
            "received": len(received),
            "offset_error_p50_ms": float(np.percentile(err, 50) * 1e3),
            "offset_error_p99_ms": float(np.percentile(err, 99) * 1e3),
            "offset_error_max_ms": float(err.max() * 1e3),
            "recorded_duration_s": float(want[-1] - want[0]),
            "played_duration_s": float(got[-1] - got[0]),
        }
    print(json.dumps(results, indent=1))
    (tmp_path / "play_vs_canplayer.json").write_text(json.dumps(results, indent=1))
