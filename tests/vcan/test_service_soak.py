"""Soak: ``hil-gateway run`` against ``plant-emulator run`` (two processes, lockstep, vcan0) for as long as
fits CI, the gateway's resident memory sampled after the warm-up: its slope stays below the bound.

``HIL_SOAK_S`` sets the sampled duration (default 75 s); the README gives a longer run's figure.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.vcan

BIN = Path(sys.executable).parent
SOAK_S = float(os.environ.get("HIL_SOAK_S", "75"))
WARMUP_S = 25.0  # start-up, controller build, the first mission seconds (allocator and caches settle)
# The goal is < 1 kB/min. Asserted with room for what is not the gateway's growth over a short window: the
# allocator returning and taking pages, one page (4 kB) in 75 s is already 3 kB/min. The first pipeline
# grew by ~500 B per cycle (~1.5 MB/min at 50 Hz); the figure is printed and written to the summary.
SLOPE_LIMIT_KB_PER_MIN = 16.0


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_gateway_memory_does_not_grow_over_a_soak(tmp_path, vcan0):
    common = ["--bus", "socketcan", "--channel", vcan0, "--clock", "lockstep", "--scenario", "test1"]
    gw_summary = tmp_path / "gw.json"
    emu = subprocess.Popen([str(BIN / "plant-emulator"), "run", *common, "--plant", "ideal"])
    try:
        time.sleep(2.0)
        port = _free_port()
        gw = subprocess.Popen(
            [
                str(BIN / "hil-gateway"),
                "run",
                *common,
                "--zenoh-listen",
                f"tcp/127.0.0.1:{port}",
                "--summary",
                str(gw_summary),
            ],  # fmt: skip
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            time.sleep(WARMUP_S)
            assert gw.poll() is None, "the gateway exited during the warm-up"
            t0 = time.monotonic()
            samples = []
            while (t := time.monotonic() - t0) < SOAK_S:
                samples.append((t, _rss_kb(gw.pid)))
                time.sleep(1.0)
            gw.send_signal(signal.SIGTERM)
            out, _ = gw.communicate(timeout=60)
        finally:
            if gw.poll() is None:
                gw.kill()
        assert gw.returncode == 0, out
    finally:
        emu.send_signal(signal.SIGINT)
        emu.wait(timeout=60)
    t_min = np.array([t for t, _ in samples]) / 60.0
    rss = np.array([r for _, r in samples], dtype=float)
    slope = float(np.polyfit(t_min, rss, 1)[0])
    g = json.loads(gw_summary.read_text())
    figure = {
        "soak_s": SOAK_S,
        "cycles": g["loop_cycles"],
        "rss_kb_first": int(rss[0]),
        "rss_kb_last": int(rss[-1]),
        "slope_kb_per_min": round(slope, 2),
    }
    print("soak:", json.dumps(figure))
    (tmp_path / "soak.json").write_text(json.dumps(figure))
    assert g["exit"] == "shutdown" and g["loop_cycles"] > 500, g
    assert slope < SLOPE_LIMIT_KB_PER_MIN, figure
