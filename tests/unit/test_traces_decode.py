"""decode: a recorded trace decodes to the signals that were sent; bad frames are listed with the reason."""

from __future__ import annotations

import csv
import math

import can
import pytest

from hil_gateway.can.codec import Codec
from hil_gateway.can.config import load_can_config
from hil_gateway.cli import main
from hil_gateway.traces.decode import ChannelMap, TraceDecoder, decode_trace, matches
from hil_gateway.traces.record import TraceRecorder, gateway_trace_recorder
from hil_gateway.traces.tracefile import read_trace

# half a scaling step of each signal (docs/can-interface.md) plus float noise
TOL = {
    "torque_nm": 0.5 * 5.0 / 1000 + 1e-9,
    "position_m": 0.5e-6 + 1e-12,
    "wheel_speed_radps": 0.5 * 2 * math.pi / (65536 * 40) + 1e-12,
    "wheel_angle_rad": 0.5 * 2 * math.pi / (65536 * 40) + 1e-12,
    "latitude_deg": 0.5 * 180 / 2**39 + 1e-12,
    "longitude_deg": 0.5 * 180 / 2**39 + 1e-12,
    "height_m": 0.5e-4 + 1e-12,
    "vel_north_mps": 0.001 + 1e-12,
    "vel_east_mps": 0.001 + 1e-12,
    "vel_up_mps": 0.001 + 1e-12,
    "roll_rad": 0.5 * math.radians(0.01) + 1e-12,
    "pitch_rad": 0.5 * math.radians(0.01) + 1e-12,
    "azimuth_rad": 0.5 * math.radians(0.01) + 1e-12,
    "azimuth_rate_radps": 0.5 * math.radians(0.01) + 1e-12,
    "gps_week_time_s": 0.0005 + 1e-9,
    "solve_s": 0.5e-4 + 1e-12,
}


def make_run(n_cycles: int = 12, t0: float = 1_765_000_000.0):
    """Frames of a synthetic run on two buses, the signals each carries, and the bad frames injected.

    Returns (frames in time order, expected [(t, device, kind, {signal: value})], bad [(t, reason)]).
    """
    cfg = load_can_config()
    codec = Codec(cfg)
    frames: list[can.Message] = []
    expected: list[tuple[float, str, str, dict]] = []
    bad: list[tuple[float, str]] = []
    t = t0

    def put(msg: can.Message, channel: str, signals=None, device=None, kind=None) -> float:
        nonlocal t
        t += 0.0003
        msg.timestamp = t
        msg.channel = channel
        frames.append(msg)
        if signals is not None:
            expected.append((t, device, kind, signals))
        return t

    for k in range(n_cycles):
        put(codec.encode_sync(), "can0", {}, "gateway", "sync")
        put(codec.encode_sync(), "can1", {}, "gateway", "sync")
        pva = dict(
            gps_week_time_s=345600.0 + 0.02 * k,
            latitude_deg=39.97 + 1e-6 * k,
            longitude_deg=116.316 - 2e-6 * k,
            height_m=48.3 + 0.01 * k,
            vel_north_mps=0.8,
            vel_east_mps=-0.25 + 0.01 * k,
            vel_up_mps=0.0,
            roll_rad=0.002,
            pitch_rad=-0.001,
            azimuth_rad=1.2 + 0.001 * k,
            azimuth_rate_radps=0.05,
        )
        pieces = codec.encode_ins_pva(**pva)
        drop_piece = k == 5  # one fast packet loses its third piece
        for w in range(1, 5):
            node = codec.drive_node(w)
            torque = 2.0 * math.sin(0.3 * k + w)
            put(
                codec.encode_drive_command(node, 0x0F, torque),
                "can0",
                {"controlword": 0x0F, "torque_nm": torque},
                f"drive{w}",
                "drive_command",
            )
            put(
                codec.encode_drive_status(node, 0x1237, torque * 0.9),
                "can0",
                {"statusword": 0x1237, "torque_nm": torque * 0.9},
                f"drive{w}",
                "drive_status",
            )
            speed, angle = 5.0 + 0.1 * k - w, (0.1 * k * w) % (2 * math.pi)
            put(
                codec.encode_drive_motion(node, speed, angle),
                "can0",
                {"wheel_speed_radps": speed, "wheel_angle_rad": angle},
                f"drive{w}",
                "drive_motion",
            )
            # fast-packet pieces interleaved with the drive frames
            piece = pieces.pop(0) if pieces else None
            if piece is not None and not (drop_piece and w == 3):
                put(piece, "can0")
        while pieces:
            put(pieces.pop(0), "can0")
        if not drop_piece:
            expected.append((t, "ins", "ins_pva", pva))
        for leg in range(1, 5):
            for cyl in range(1, 7):
                node = codec.cylinder_node(leg, cyl)
                pos = 0.05 + 0.001 * (leg * 6 + cyl) + 1e-4 * k
                put(
                    codec.encode_cylinder_command(node, 0x0F, pos),
                    "can1",
                    {"controlword": 0x0F, "position_m": pos},
                    f"leg{leg}.cyl{cyl}",
                    "cylinder_command",
                )
        status = codec.encode_gateway_status("running", k % 2, "widen" if k % 2 else "track", solve_s=0.0042)
        if k == 7:  # corrupt the CRC byte
            status.data = bytearray([status.data[0] ^ 0xFF]) + status.data[1:]
            bad.append((put(status, "can0"), "bad_crc"))
        elif k == 8:  # the counter now jumps by 2 over the dropped frame: dropped too (codec re-syncs on it)
            bad.append((put(status, "can0"), "counter_skip"))
        else:
            put(
                status,
                "can0",
                {
                    "mode": "running",
                    "gamma": k % 2,
                    "behaviour": "widen" if k % 2 else "track",
                    "solve_s": 0.0042,
                    "solver_ok": True,
                },
                "gateway",
                "gateway_status",
            )
        if k == 3:
            bad.append(
                (
                    put(can.Message(arbitration_id=0x6AB, data=[1, 2, 3], is_extended_id=False), "can0"),
                    "unknown_id",
                )
            )
            short = codec.encode_drive_status(codec.drive_node(2), 0x1237, 0.0)
            short.data = short.data[:3]
            short.dlc = 3
            bad.append((put(short, "can0"), "bad_length"))
    # the fast packet that lost a piece is reported when the next one starts (k = 6): find that frame
    return frames, expected, bad


def _read_signals(path):
    rows = list(csv.DictReader(open(path, newline="")))
    by_msg: dict[tuple[str, str, str], dict[str, str]] = {}
    for r in rows:
        key = (f"{float(r['timestamp_s']):.6f}", r["device"], r["kind"])
        if r["signal"]:
            by_msg.setdefault(key, {})[r["signal"]] = r["value"]
        else:
            by_msg.setdefault(key, {})
    return by_msg


def _same(signal: str, want, got: str) -> bool:
    if isinstance(want, bool):
        return got == str(int(want))
    if isinstance(want, str) or isinstance(want, int):
        return got == str(want)
    tol = TOL[signal]
    value = float(got)
    if signal == "wheel_angle_rad":  # wraps; compare on the circle
        d = (value - want + math.pi) % (2 * math.pi) - math.pi
        return abs(d) <= tol
    return abs(value - want) <= tol


@pytest.mark.parametrize("suffix", [".blf", ".log", ".asc", ".trc"])
def test_recorded_trace_decodes_to_the_signals_that_were_sent(tmp_path, suffix):
    frames, expected, bad = make_run()
    trace = tmp_path / f"run{suffix}"
    with gateway_trace_recorder(trace, load_can_config()) as rec:
        for m in frames:
            rec.on_message_received(m)
    out = tmp_path / "run.csv"
    rc = main(["decode", str(trace), "-o", str(out), "--progress", "never"])
    assert rc == 0
    got = _read_signals(out)
    # ASC stores times relative to its first frame: the bus map keeps the exact start, so times come back
    n_checked = 0
    near = {}  # (device, kind) -> decoded time stamps; ASC keeps times to the microsecond
    for ts, device, kind in got:
        near.setdefault((device, kind), []).append(ts)
    for t, device, kind, signals in expected:
        stamp = min(near.get((device, kind), ["nan"]), key=lambda x: abs(float(x) - t))
        assert abs(float(stamp) - t) <= 1.5e-6, f"{t} {device} {kind} missing from the decoded CSV"
        key = (stamp, device, kind)
        for name, value in signals.items():
            assert name in got[key], (key, name)
            assert _same(name, value, got[key][name]), (key, name, value, got[key][name])
            n_checked += 1
    assert n_checked > 1000
    # every expected message and nothing else (the lost fast packet does not appear)
    assert len(got) == len(expected)
    bad_rows = list(csv.DictReader(open(tmp_path / "run.bad.csv", newline="")))
    reasons = [r["reason"] for r in bad_rows]
    assert sorted(reasons) == sorted([r for _, r in bad] + ["fast_packet_incomplete"])
    for t, reason in bad:
        assert any(r["reason"] == reason and abs(float(r["timestamp_s"]) - t) <= 1.5e-6 for r in bad_rows)


def test_decoder_counts_per_kind_and_reason():
    frames, expected, bad = make_run(n_cycles=4)
    cfg = load_can_config()
    dec = TraceDecoder(Codec(cfg), ChannelMap({"drive": "can0", "leg": "can1"}))
    for m in frames:
        dec.feed(m)
    st = dec.stats
    assert st.frames == len(frames)
    assert st.decoded == len(expected)
    assert st.per_kind["drive_motion"] == 16 and st.per_kind["ins_pva"] == 4
    assert st.pending == 4 * 4  # 4 of the 5 pieces of each INSPVACMP
    assert dict(st.bad) == {"unknown_id": 1, "bad_length": 1}


def test_channel_map_by_name_number_and_explicit():
    cm = ChannelMap({"drive": "can0", "leg": "can1"}, explicit={"bench": "leg"})
    assert cm("can0") == "drive" and cm(0) == "drive" and cm("vcan1") == "leg" and cm(1) == "leg"
    assert cm("bench") == "leg" and cm("elsewhere") == "drive" and cm(None) == "drive"
    assert cm("leg") == "leg" and cm("drive") == "drive"
    with pytest.raises(ValueError, match="not in the configuration"):
        ChannelMap({"drive": "can0"}, explicit={"x": "nope"})


def test_plot_selectors():
    assert matches("wheel_speed_radps", "drive3", "wheel_speed_radps")
    assert matches("drive1.torque_nm", "drive1", "torque_nm") and not matches(
        "drive1.torque_nm", "drive2", "torque_nm"
    )
    assert matches("leg2.cyl*.position_m", "leg2.cyl5", "position_m")
    assert not matches("leg2.cyl*.position_m", "leg3.cyl5", "position_m")


def test_plot_writes_pngs(tmp_path, capsys):
    frames, _, _ = make_run(n_cycles=6)
    trace = tmp_path / "p.log"
    with TraceRecorder(trace) as rec:
        for m in frames:
            rec.on_message_received(m)
    rc = main(
        [
            "decode",
            str(trace),
            "--plot",
            "wheel_speed_radps",
            "--plot",
            "ins.vel_east_mps",
            "--plot",
            "nothing_like_this",
            "--plot-dir",
            str(tmp_path / "png"),
            "--progress",
            "never",
        ]
    )
    assert rc == 1  # a --plot that matches nothing fails, with a clear line, and draws no empty PNG
    assert "--plot nothing_like_this: no numeric signal" in capsys.readouterr().err
    pngs = sorted(p.name for p in (tmp_path / "png").glob("*.png"))
    assert pngs == ["ins.vel_east_mps.png", "wheel_speed_radps.png"]
    assert (tmp_path / "png" / "wheel_speed_radps.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_decode_errors_are_clear(tmp_path, capsys):
    assert main(["decode", str(tmp_path / "nope.blf")]) == 2
    assert "no such trace file" in capsys.readouterr().err
    bad_cfg = tmp_path / "g.toml"
    bad_cfg.write_text("[can]\ncontrol_period_s = -1\n")
    trace = tmp_path / "t.log"
    trace.write_text("(1.000000) can0 080#\n")
    assert main(["decode", str(trace), "--config", str(bad_cfg)]) == 2
    assert "control_period_s" in capsys.readouterr().err
    # --strict: a bad frame makes the exit status 1
    trace.write_text("(1.000000) can0 6AB#010203\n")
    assert main(["decode", str(trace), "--strict", "--progress", "never"]) == 1
    assert len(list(read_trace(trace))) == 1


def test_plots_use_mission_time_from_the_first_running_status():
    codec = Codec(load_can_config())
    frames = []
    for k, mode in enumerate(["init", "ready", "ready", "running", "running"]):
        msg = codec.encode_gateway_status(mode, 0, "track")
        msg.timestamp, msg.channel = 100.0 + 0.02 * k, "can0"
        frames.append(msg)
    marks: dict = {}
    decoder = TraceDecoder(codec, ChannelMap({"drive": "can0", "leg": "can1"}))
    series = decode_trace(frames, decoder, None, None, plot_patterns=["gamma"], marks=marks)
    assert marks["mission_start_s"] == pytest.approx(0.06)  # the fourth frame, 60 ms after the first
    assert len(series["gamma"]) == 1
