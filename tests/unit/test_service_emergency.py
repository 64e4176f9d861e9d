"""The last line of defence of ``hil-gateway run`` (service.runner.serve): an unexpected exception in the
loop stops the drives (zero torque, quick stop, disable voltage) before the exit, and the summary is still
written. Against the real plant emulator, in process, lockstep over python-can ``virtual``."""

from __future__ import annotations

import json
import os
import time
from contextlib import ExitStack

import numpy as np

from hil_gateway.can.buses import with_interface
from hil_gateway.can.cia402 import Cia402State, Controlword
from hil_gateway.can.codec import Codec
from hil_gateway.can.config import load_can_config
from hil_gateway.control.types import ControlCommand
from hil_gateway.hil.plant_side import DirectBuses, PlantSide
from hil_gateway.service.config import ServiceConfig
from hil_gateway.service.runner import EXIT_EXCEPTION, make_scheduler, open_service, serve
from hil_gateway.world.scenario import load_scenario
from plant_emulator.config import EmulatorConfig
from plant_emulator.profile import load_plant_profile


class Recorder:
    """Every frame the plant side received (the gateway's frames)."""

    def __init__(self):
        self.frames = []

    def on_message_received(self, msg):
        self.frames.append(msg)


class FailingController:
    """Drives forward with a fixed torque, then its step raises (a bug deep in the controller)."""

    def __init__(self, fail_after: int, recorder: Recorder):
        self.steps, self.fail_after, self.recorder = 0, fail_after, recorder
        self.failed_at_frame: int | None = None

    def step(self, t_s, x, obstacles=(), legs=None):
        self.steps += 1
        if self.steps > self.fail_after:
            self.failed_at_frame = len(self.recorder.frames)
            raise RuntimeError("controller bug")
        return ControlCommand(np.full(4, 1.0), np.zeros(4), 1.4, 0.0, 0, "track", 1e-3, True, np.zeros(3))


def test_an_exception_in_the_loop_stops_and_disables_the_drives_and_writes_the_summary(tmp_path):
    can_cfg = with_interface(
        load_can_config(), "virtual", prefix=f"emerg-{os.getpid()}-{time.monotonic_ns()}"
    )
    scenario = load_scenario("test1")
    cfg = ServiceConfig(clock="lockstep", scenario="test1")
    rec = Recorder()
    ctrl = FailingController(40, rec)
    summary_path = tmp_path / "summary.json"
    with ExitStack() as stack:
        direct = DirectBuses(can_cfg, rec)
        stack.callback(direct.shutdown)
        emu_cfg = EmulatorConfig(clock="lockstep", status_period_s=0.0)
        side = PlantSide(can_cfg, scenario, direct, emu_cfg, None, plant=load_plant_profile("ideal"))
        gw = open_service(
            stack,
            cfg,
            can_cfg,
            scenario,
            use_zenoh=False,
            pump=lambda: side.emulator.poll(0.0),
            controller=ctrl,
        )
        sched = make_scheduler(cfg, can_cfg.control_period_s)
        code, summary = serve(gw, sched, summary_path=summary_path, max_cycles=1000)
        drive_states = [d.sm.state for d in side.emulator.drives]
        torques = [d.torque_actual_nm for d in side.emulator.drives]
    assert code == EXIT_EXCEPTION and ctrl.failed_at_frame is not None
    written = json.loads(summary_path.read_text())
    assert written["exit"] == "exception" and written["error"] == "RuntimeError: controller bug"
    assert any("controller bug" in line for line in written["traceback"])
    assert written["mode"] == "running" and written["loop_cycles"] > 40  # it was running when it failed
    assert written["drives_disabled"] and written["emergency_rpdos"] > 0
    # what the drives received after the failure: zero torque, quick stop first, then disable voltage
    codec = Codec(can_cfg)
    after = [codec.decode(m, can_cfg.drives.bus) for m in rec.frames[ctrl.failed_at_frame :]]
    cmds = [d for d in after if d is not None and d.kind == "drive_command"]
    assert {d.device for d in cmds} == {"drive1", "drive2", "drive3", "drive4"}
    assert all(d.signals["torque_nm"] == 0.0 for d in cmds)
    words = [int(d.signals["controlword"]) for d in cmds if d.device == "drive1"]
    assert words[0] == Controlword.QUICK_STOP and words[-1] == Controlword.DISABLE_VOLTAGE
    assert all(s is Cia402State.SWITCH_ON_DISABLED for s in drive_states), drive_states
    assert all(t == 0.0 for t in torques)
