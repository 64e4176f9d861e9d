"""Perception stand-in: detection range, latency, stamps, garbage and silence modes."""

from __future__ import annotations

import os
import socket
import time
from contextlib import ExitStack

import zenoh

from hil_gateway.can.buses import with_interface
from hil_gateway.can.config import load_can_config
from hil_gateway.hil.perception_standin import (
    PerceptionStandIn,
    PerceptionStandInConfig,
    ZenohPerceptionStandIn,
)
from hil_gateway.hil.plant_side import DirectBuses, PlantSide
from hil_gateway.perception.obstacles import ObstacleTable, PerceptionConfig
from hil_gateway.perception.schema import parse_obstacle_event
from hil_gateway.perception.zenoh_link import GatewayZenoh, load_config
from hil_gateway.world.scenario import load_scenario
from plant_emulator.config import EmulatorConfig
from plant_emulator.profile import load_plant_profile


def _pose(sc, s_m):
    return sc.path.pose_at(s_m)


def test_publishes_only_within_range_after_latency():
    sc = load_scenario("test4")
    out: list[tuple[float, bytes]] = []
    t_now = [0.0]
    p = PerceptionStandIn(
        sc,
        PerceptionStandInConfig(period_s=0.1, latency_s=0.25, detection_range_m=5.0),
        lambda b: out.append((t_now[0], b)),
    )
    box_s = next(o.s_m for o in sc.obstacles if o.id == "box1")
    for k in range(31):  # 3 s at 0.1 s steps, robot 6 m before the box: out of range
        t_now[0] = 0.1 * k
        p.step(t_now[0], *_pose(sc, box_s - 6.0))
    assert out == []
    for k in range(31, 41):
        t_now[0] = 0.1 * k
        p.step(t_now[0], *_pose(sc, box_s - 4.0))
    assert out, "box1 within 5 m must be published"
    t_pub, payload = out[0]
    ev = parse_obstacle_event(payload, now_s=t_pub)
    assert ev.id == "box1" and abs(t_pub - ev.stamp_s - 0.25) < 0.051
    assert abs(ev.stamp_s - 3.1) < 1e-9  # first measurement at the new pose


def test_garbage_and_silent_modes():
    sc = load_scenario("test4")
    out: list[bytes] = []
    p = PerceptionStandIn(sc, PerceptionStandInConfig(latency_s=0.0), out.append)
    box_s = sc.obstacles[0].s_m
    p.garbage = True
    p.step(0.0, *_pose(sc, box_s - 1.0))
    table = ObstacleTable()
    table.ingest(out, 0.0)
    assert table.accepted == 0 and sum(table.rejected.values()) == len(out) > 0
    p.silent = True
    out.clear()
    p.step(1.0, *_pose(sc, box_s - 1.0))
    assert out == []


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_on_zenoh_with_liveliness():
    sc = load_scenario("test4")
    port = _free_port()
    gw = GatewayZenoh.open(load_config(listen=[f"tcp/127.0.0.1:{port}"]))
    sess = zenoh.open(load_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        zp = ZenohPerceptionStandIn(
            sess, lambda pub: PerceptionStandIn(sc, PerceptionStandInConfig(latency_s=0.0), pub)
        )
        table = ObstacleTable(PerceptionConfig())
        end = time.monotonic() + 5.0
        while not table.perception_alive and time.monotonic() < end:
            for key, alive in gw.liveliness.drain():
                table.liveliness(key, alive)
            time.sleep(0.01)
        assert table.perception_alive
        time.sleep(0.2)
        zp.step(0.0, *_pose(sc, sc.obstacles[0].s_m - 1.0))
        end = time.monotonic() + 5.0
        while not table.accepted and time.monotonic() < end:
            table.ingest(gw.obstacles.drain(), 0.0)
            time.sleep(0.01)
        assert [e.id for e in table.visible(0.0)] == ["box1"]
        zp.go_silent()
        end = time.monotonic() + 5.0
        while table.perception_alive and time.monotonic() < end:
            for key, alive in gw.liveliness.drain():
                table.liveliness(key, alive)
            time.sleep(0.01)
        assert not table.perception_alive
        zp.close()
    finally:
        sess.close()
        gw.close()


def test_a_realtime_plant_side_stamps_events_in_unix_time_from_its_clock():
    """Realtime: the plant starts (and may skip time) after the stand-in was made; the plant side passes
    the stand-in the Unix time of its clock's origin every period, so an event measured now is stamped
    now (a stamp offset fixed at set-up made every Test 4 event of a realtime SocketCAN run stale)."""
    sc = load_scenario("test4")
    box_s = next(o.s_m for o in sc.obstacles if o.id == "box1")
    out: list[bytes] = []
    core = PerceptionStandIn(sc, PerceptionStandInConfig(period_s=0.02, latency_s=0.0), out.append)
    can_cfg = with_interface(
        load_can_config(), "virtual", prefix=f"stamp-{os.getpid()}-{time.monotonic_ns()}"
    )
    with ExitStack() as stack:
        direct = DirectBuses(can_cfg)
        stack.callback(direct.shutdown)
        side = PlantSide(
            can_cfg, sc, direct, EmulatorConfig(clock="realtime"), core, plant=load_plant_profile("ideal")
        )
        emu = side.emulator
        emu.physics.state[:3] = _pose(sc, box_s - 2.0)  # at rest 2 m before box1
        time.sleep(0.3)  # the plant's clock starts later than the stand-in
        emu.start()
        time.sleep(0.3)
        emu.clock.skip(0.2)  # the plant fell behind and skipped 0.2 s of wall time
        t_end = time.monotonic() + 5.0
        while (not out or emu.clock.target_time_s() - emu.t_s > 0.006) and time.monotonic() < t_end:
            emu.poll(0.0)  # it catches up with its clock; each period steps the stand-in
    assert out, "box1 2 m ahead must be published"
    ev = parse_obstacle_event(out[-1], now_s=time.time())
    assert abs(ev.stamp_s - time.time()) < 0.05  # set-up time and the skip do not age it
