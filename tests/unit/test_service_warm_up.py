"""The service warms its controller up before the control loop (EventMpcController.warm_up): the first
calls' cost (compiled code, QP set-up, caches) is not paid in the first running cycle."""

from __future__ import annotations

import os
import time
from contextlib import ExitStack

import numpy as np

from hil_gateway.can.buses import with_interface
from hil_gateway.can.config import load_can_config
from hil_gateway.service.config import ServiceConfig
from hil_gateway.service.runner import open_service
from hil_gateway.world.scenario import load_scenario


class WarmableController:
    def __init__(self) -> None:
        self.warmed: list[np.ndarray] = []
        self.steps = 0

    def warm_up(self, x0: np.ndarray) -> float:
        self.warmed.append(np.array(x0))
        return 0.0

    def step(self, t_s, x, obstacles=(), legs=None):  # pragma: no cover - no cycle runs here
        self.steps += 1
        raise AssertionError("no control cycle in this test")


def test_open_service_warms_the_controller_up_once_from_the_scenarios_start_before_any_cycle():
    can_cfg = with_interface(load_can_config(), "virtual", prefix=f"warm-{os.getpid()}-{time.monotonic_ns()}")
    scenario = load_scenario("test1")
    ctrl = WarmableController()
    with ExitStack() as stack:
        gw = open_service(
            stack, ServiceConfig(clock="lockstep"), can_cfg, scenario, use_zenoh=False, controller=ctrl
        )
        assert gw.cycles == 0
    assert len(ctrl.warmed) == 1 and ctrl.steps == 0
    np.testing.assert_array_equal(ctrl.warmed[0], scenario.initial_state)
