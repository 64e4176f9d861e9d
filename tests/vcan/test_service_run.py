"""``hil-gateway run`` as a process against ``plant-emulator run`` (another process, another author's code)
on vcan0, lockstep: start-up through CiA 402, MPC in command, SIGTERM -> torque ramp and drives disabled."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.vcan

BIN = Path(sys.executable).parent


def test_run_starts_drives_runs_and_shuts_down_on_sigterm(tmp_path, vcan0):
    emu_summary, gw_summary = tmp_path / "emu.json", tmp_path / "gw.json"
    common = ["--bus", "socketcan", "--channel", vcan0, "--clock", "lockstep", "--scenario", "test1"]
    emu_cmd = [str(BIN / "plant-emulator"), "run", *common, "--plant", "ideal", "--summary", str(emu_summary)]
    emu = subprocess.Popen(emu_cmd)
    try:
        time.sleep(2.0)
        gw = subprocess.Popen(
            [str(BIN / "hil-gateway"), "run", *common, "--no-zenoh", "--summary", str(gw_summary)],
            stdout=subprocess.PIPE,
            text=True,
        )
        time.sleep(25.0)  # start-up (imports, controller build) and a few hundred cycles
        gw.send_signal(signal.SIGTERM)
        out, _ = gw.communicate(timeout=60)
        assert gw.returncode == 0, out
    finally:
        emu.send_signal(signal.SIGINT)
        emu.wait(timeout=60)
    g = json.loads(gw_summary.read_text())
    assert g["mode"] == "shutdown" and g["safe_stops"] == 0, g
    assert g["loop_cycles"] > 50 and g["mission_t_s"] > 0.5
    assert not g["nodes_enabled"]  # every node left OPERATION ENABLED
    assert g["frame_errors"] == {}
    e = json.loads(emu_summary.read_text())
    # drives were disabled before the gateway went quiet: none timed out into FAULT
    assert not any(k.startswith("rpdo_timeout") for k in e["stats"]), e["stats"]
    assert e["collisions"] == 0
