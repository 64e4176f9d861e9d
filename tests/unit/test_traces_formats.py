"""Every python-can trace format round-trips a gateway run with its meaning (docs/traces.md "Trace formats").

A two-bus run recorded with the gateway's recorder into each format and decoded by ``hil-gateway decode``
(which reads the trace's bus map) gives the same signals, on the same buses, as the frames that were
recorded; times to the microsecond (absolute, also for ``.asc``); direction flags where the format keeps
them. ``.csv`` and ``.db`` keep no channel: one bus round-trips, two are refused at recording. Corrupt
files and ``.mf4`` without asammdf end in one clear line.
"""

from __future__ import annotations

import csv
import io
import math
import subprocess
import sys

import can
import pytest

from hil_gateway.can.codec import Codec
from hil_gateway.can.config import load_can_config
from hil_gateway.cli import main
from hil_gateway.traces.busmap import DIRECTION_FORMATS, gateway_sent_ids, read_bus_map, sidecar_path
from hil_gateway.traces.decode import ChannelMap, TraceDecoder, decode_trace
from hil_gateway.traces.record import gateway_trace_recorder
from hil_gateway.traces.tracefile import TraceError, read_trace

try:
    import asammdf  # noqa: F401

    HAVE_ASAMMDF = True
except ImportError:
    HAVE_ASAMMDF = False
NEEDS_ASAMMDF = pytest.mark.skipif(
    not HAVE_ASAMMDF, reason="asammdf (the optional [mf4] extra) not installed; the .mf4 error test runs"
)
CHANNEL_FORMATS = [
    ".log",
    ".blf",
    ".asc",
    ".trc",
    pytest.param(".mf4", marks=NEEDS_ASAMMDF),
    ".log.gz",
    ".asc.gz",
]
T0 = 1_765_000_000.123456


def run_frames(n_cycles: int = 6, buses: tuple[str, ...] = ("can0", "can1")) -> list[can.Message]:
    """A gateway run on the default config's wires can0 (drive) and can1 (leg), direction flags unset."""
    codec = Codec(load_can_config())
    out: list[can.Message] = []
    t = T0

    def put(msg: can.Message, channel: str) -> None:
        nonlocal t
        if channel not in buses:
            return
        t += 0.000217
        msg.timestamp, msg.channel = t, channel
        out.append(msg)

    for k in range(n_cycles):
        put(codec.encode_sync(), "can0")
        put(codec.encode_sync(), "can1")
        for w in range(1, 5):
            node = codec.drive_node(w)
            put(codec.encode_drive_command(node, 0x0F, 0.4 * math.sin(k + w)), "can0")
            put(codec.encode_drive_status(node, 0x1237, 0.3 * math.cos(k + w)), "can0")
            put(codec.encode_drive_motion(node, 2.0 + 0.1 * k, 0.01 * k * w), "can0")
        for piece in codec.encode_ins_pva(
            gps_week_time_s=3600.0 + 0.02 * k,
            latitude_deg=39.97 + 1e-6 * k,
            longitude_deg=116.316,
            height_m=48.0,
            vel_north_mps=0.7,
            vel_east_mps=0.01 * k,
            vel_up_mps=0.0,
            roll_rad=0.0,
            pitch_rad=0.0,
            azimuth_rad=1.0,
            azimuth_rate_radps=0.0,
        ):
            put(piece, "can0")
        for leg in range(1, 5):
            for cyl in range(1, 7):
                node = codec.cylinder_node(leg, cyl)
                put(codec.encode_cylinder_command(node, 0x0F, 0.05 + 1e-4 * k), "can1")
                put(codec.encode_cylinder_status(node, 0x1237, 0.05 + 1e-4 * k), "can1")
        put(codec.encode_gateway_status("running", k % 2, "track", 0.003), "can0")
    return out


def _rows(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def _expected_rows(frames: list[can.Message]) -> list[dict[str, str]]:
    cfg = load_can_config()
    buf = io.StringIO()
    decode_trace(frames, TraceDecoder(Codec(cfg), ChannelMap({"drive": "can0", "leg": "can1"})), buf, None)
    return _rows(buf.getvalue())


def _assert_same_signals(want: list[dict[str, str]], got: list[dict[str, str]]) -> None:
    assert len(got) == len(want) > 0
    for w, g in zip(want, got, strict=True):
        assert abs(float(w["timestamp_s"]) - float(g["timestamp_s"])) <= 1.5e-6, (w, g)
        for col in ("bus", "can_id", "frame", "kind", "device", "signal", "value"):
            assert w[col] == g[col], (col, w, g)


def _record(path, frames) -> None:
    with gateway_trace_recorder(path, load_can_config()) as rec:
        for m in frames:
            rec.on_message_received(m)


@pytest.mark.parametrize("suffix", CHANNEL_FORMATS)
def test_two_bus_run_round_trips_with_channels_times_and_directions(tmp_path, suffix, capsys):
    frames = run_frames()
    trace = tmp_path / f"run{suffix}"
    _record(trace, frames)
    bus_map = read_bus_map(trace)
    assert [w.buses for w in bus_map.wires] == [("drive",), ("leg",)]
    out = tmp_path / "signals.csv"
    assert main(["decode", str(trace), "-o", str(out), "--progress", "never", "--strict"]) == 0
    captured = capsys.readouterr()
    assert "0 bad" in captured.out and "warning" not in captured.err
    _assert_same_signals(_expected_rows(frames), _rows(out.read_text()))
    back = list(read_trace(trace))
    assert [bytes(m.data) for m in back] == [bytes(m.data) for m in frames]
    if suffix.removesuffix(".gz") in DIRECTION_FORMATS:
        sent = gateway_sent_ids(load_can_config())
        assert [m.is_rx for m in back] == [m.is_extended_id or m.arbitration_id not in sent for m in frames]


@pytest.mark.parametrize("suffix", [".csv", ".db"])
def test_formats_without_channel_round_trip_one_bus_and_refuse_two(tmp_path, suffix, capsys):
    with pytest.raises(ValueError, match="keep no channel"):
        gateway_trace_recorder(tmp_path / f"two{suffix}", load_can_config())
    cfg = load_can_config()
    import dataclasses

    one_wire = dataclasses.replace(
        cfg,
        buses={"drive": cfg.buses["drive"], "leg": cfg.buses["drive"]},  # both groups on one wire (can0)
    )
    frames = [m for m in run_frames() if m.channel == "can0"]
    frames += [
        m for m in run_frames(buses=("can1",)) if m.arbitration_id != 0x080
    ]  # the cylinders' frames on the same wire
    for m in frames:
        m.channel = "can0"
    frames.sort(key=lambda m: m.timestamp)
    trace = tmp_path / f"one{suffix}"
    with gateway_trace_recorder(trace, one_wire) as rec:
        for m in frames:
            rec.on_message_received(m)
    bus_map = read_bus_map(trace)
    assert bus_map.wires[0].channel is None and bus_map.wires[0].buses == ("drive", "leg")
    if suffix == ".db":  # inside the file too
        sidecar_path(trace).unlink()
        assert read_bus_map(trace).wires[0].buses == ("drive", "leg")
    out = tmp_path / "signals.csv"
    assert main(["decode", str(trace), "-o", str(out), "--progress", "never", "--strict"]) == 0
    assert "0 bad" in capsys.readouterr().out
    got = _rows(out.read_text())
    kinds = {r["kind"] for r in got}
    assert {"cylinder_status", "drive_status", "ins_pva", "gateway_status"} <= kinds
    assert {r["bus"] for r in got} == {"drive"}  # one wire: the codec decodes every alias on it


@pytest.mark.parametrize("suffix", [".asc", ".trc"])
def test_the_map_inside_the_file_is_enough(tmp_path, suffix, capsys):
    frames = run_frames(n_cycles=2)
    trace = tmp_path / f"run{suffix}"
    _record(trace, frames)
    sidecar_path(trace).unlink()
    bus_map = read_bus_map(trace)
    assert [w.buses for w in bus_map.wires] == [("drive",), ("leg",)]
    assert main(["decode", str(trace), "-o", str(tmp_path / "s.csv"), "--progress", "never", "--strict"]) == 0
    capsys.readouterr()
    if suffix == ".asc":  # the exact start came from inside the file too
        assert abs(next(iter(read_trace(trace))).timestamp - frames[0].timestamp) <= 1.5e-6


def _one_line_failure(argv: list[str]) -> tuple[int, str]:
    run = subprocess.run(
        [sys.executable, "-m", "hil_gateway.cli", *argv], capture_output=True, text=True, timeout=120
    )
    return run.returncode, run.stderr


@pytest.mark.parametrize(
    "suffix", [".blf", ".asc", ".trc", ".log", ".csv", ".db", pytest.param(".mf4", marks=NEEDS_ASAMMDF)]
)
def test_a_corrupt_trace_fails_with_one_clear_line(tmp_path, suffix):
    good = tmp_path / f"good{suffix}"
    frames = run_frames(n_cycles=3, buses=("can0",))
    cfg = load_can_config()
    import dataclasses

    one = dataclasses.replace(cfg, buses={"drive": cfg.buses["drive"], "leg": cfg.buses["drive"]})
    with gateway_trace_recorder(good, one) as rec:
        for m in frames:
            rec.on_message_received(m)
    data = good.read_bytes()
    bad = tmp_path / f"bad{suffix}"
    if suffix in (".blf", ".mf4", ".db"):  # binary: keep the head, scramble the rest
        bad.write_bytes(data[: len(data) // 3] + bytes((b * 7 + 3) % 256 for b in data[len(data) // 3 :]))
    else:  # text: a frame line in the middle that is broken (a data byte, or the time, is no number)
        lines = data.decode().splitlines(keepends=True)
        k = next(
            i
            for i in range(len(lines) // 2, len(lines))
            if ("#" in lines[i] and suffix == ".log")
            or " Rx " in lines[i]
            or " Tx " in lines[i]
            or suffix == ".csv"
        )
        if suffix == ".log":
            lines[k] = lines[k].replace("#", "#ZZ", 1)
        elif suffix == ".csv":
            lines[k] = "notatime" + lines[k][lines[k].index(",") :]
        else:  # .asc, .trc: the last data byte
            text = lines[k].rstrip()
            lines[k] = text[:-2] + "ZZ\n"
        bad.write_text("".join(lines))
    decode = ["decode", str(bad), "-o", str(tmp_path / "s.csv"), "--progress", "never"]
    for argv in (decode, ["play", str(bad), "--channel", "virtual:x"]):
        rc, err = _one_line_failure(argv)
        assert rc != 0, (suffix, argv)
        assert "Traceback" not in err, err
        assert len(err.strip().splitlines()) == 1 and bad.name in err, err


def test_mf4_without_asammdf_fails_with_one_clear_line(tmp_path):
    code = (
        "import sys; sys.modules['asammdf'] = None\n"  # as if asammdf were not installed
        "from hil_gateway.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    trace = tmp_path / "x.mf4"
    trace.write_bytes(b"MDF     4.10    ")
    for argv in (
        ["decode", str(trace), "--progress", "never"],
        ["record", "--channel", "virtual:mf4x", "-o", str(tmp_path / "y.mf4"), "--duration-s", "0.1"],
    ):
        run = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120)
        assert run.returncode == 2, run.stderr
        assert "Traceback" not in run.stderr and "asammdf" in run.stderr
        assert len(run.stderr.strip().splitlines()) == 1, run.stderr


def test_txt_is_written_but_not_read(tmp_path):
    trace = tmp_path / "run.txt"
    _record(trace, run_frames(n_cycles=1))
    assert "Timestamp" in trace.read_text() or trace.stat().st_size > 0
    with pytest.raises(TraceError, match="unknown trace format"):
        list(read_trace(trace))
