"""The gateway cycle over python-can ``virtual`` against a small scripted plant (not the real emulator).

The fake plant uses the emulator's CiA 402 / NMT state machines (plant_emulator.cia402) so the master's
start-up sequence is checked against an implementation written by someone else; its "physics" is a
fixed pose and wheel speeds that follow the torque sign, enough to check the service's rules.
"""

from __future__ import annotations

import itertools
import math

import can
import numpy as np
import pytest

from hil_gateway.can.buses import CanBuses, with_interface
from hil_gateway.can.codec import Codec
from hil_gateway.can.config import load_can_config
from hil_gateway.control.types import ControlCommand
from hil_gateway.model.params import load_robot_params
from hil_gateway.perception.obstacles import Inbox
from hil_gateway.perception.schema import encode_obstacle_event
from hil_gateway.perception.zenoh_link import Received
from hil_gateway.service.config import ServiceConfig
from hil_gateway.service.gateway import Gateway
from hil_gateway.service.record import AcceptedObstacle
from hil_gateway.service.scheduler import CycleTick, LockstepScheduler
from hil_gateway.service.status import frame_errors, handling_errors
from hil_gateway.service.supervisor import Mode
from hil_gateway.world.geodesy import EnuOrigin, enu_to_geodetic
from hil_gateway.world.obstacles import ObstacleEvent
from hil_gateway.world.scenario import load_scenario
from plant_emulator.cia402 import Cia402StateMachine, NmtStateMachine

_ids = itertools.count()


class FakePlant:
    """Answers SYNC with every TPDO and an INSPVACMP; drives/cylinders run the emulator's state machines."""

    def __init__(self, cfg, codec, scenario):
        self.cfg, self.codec = cfg, codec
        self.buses = {n: can.Bus(interface="virtual", channel=b.channel) for n, b in cfg.buses.items()}
        self.nodes = {}
        for w in range(1, 5):
            self.nodes[codec.drive_node(w)] = ("drive", w)
        for leg in range(1, 5):
            for c in range(1, 7):
                self.nodes[codec.cylinder_node(leg, c)] = ("cyl", (leg, c))
        self.sm = {n: Cia402StateMachine() for n in self.nodes}
        self.nmt = {n: NmtStateMachine(n) for n in self.nodes}
        for m in self.sm.values():
            m.power_up()
        self.torque = {w: 0.0 for w in range(1, 5)}
        self.cyl_pos = {k: 0.0 for k in itertools.product(range(1, 5), range(1, 7))}
        self.origin = EnuOrigin(*scenario.origin)
        self.pose = scenario.initial_state[:3]
        self.ins_alive = True
        self.silent_drive: int | None = None
        self.after_sync: list = []  # extra senders run after each answer (spoofers, foreign masters)
        self.t = 0.0

    def pump(self):
        for name, bus in self.buses.items():
            while (msg := bus.recv(timeout=0)) is not None:
                self.handle(name, msg)

    def handle(self, bus_name, msg):
        dec = self.codec.decode(msg, bus_name)
        if dec is None:
            return
        if dec.kind == "nmt":
            for m in self.nmt.values():
                m.apply(int(dec.signals["command"]), int(dec.signals["target_node"]))
        elif dec.kind in ("drive_command", "cylinder_command") and self.nmt[dec.node].pdo_enabled:
            self.sm[dec.node].apply_controlword(int(dec.signals["controlword"]))
            if dec.kind == "drive_command":
                self.torque[dec.index[0]] = (
                    float(dec.signals["torque_nm"]) if self.sm[dec.node].operation_enabled else 0.0
                )
            elif self.sm[dec.node].operation_enabled:
                self.cyl_pos[dec.index] = float(dec.signals["position_m"])
        elif dec.kind == "sync" and bus_name == self.cfg.drives.bus:
            self.t += self.cfg.control_period_s
            self.answer_sync()
            for extra in self.after_sync:
                extra()

    def answer_sync(self):
        c, cfg = self.codec, self.cfg
        for n, (kind, idx) in self.nodes.items():
            if not self.nmt[n].pdo_enabled:
                continue
            sw = self.sm[n].statusword()
            if kind == "drive":
                if idx == self.silent_drive:
                    continue
                w = 10.0  # rad/s: rolling forward
                self.buses[cfg.drives.bus].send(c.encode_drive_status(n, sw, self.torque[idx]))
                self.buses[cfg.drives.bus].send(c.encode_drive_motion(n, w, 0.0))
            else:
                self.buses[cfg.cylinders.bus].send(c.encode_cylinder_status(n, sw, self.cyl_pos[idx]))
        if self.ins_alive:
            lat, lon, h = enu_to_geodetic(self.pose[0], self.pose[1], 0.0, self.origin)
            for f in c.encode_ins_pva(
                gps_week_time_s=self.t,
                latitude_deg=lat,
                longitude_deg=lon,
                height_m=h,
                vel_north_mps=0.0,
                vel_east_mps=1.0,
                vel_up_mps=0.0,
                roll_rad=0.0,
                pitch_rad=0.0,
                azimuth_rad=math.pi / 2 - self.pose[2],
                azimuth_rate_radps=0.0,
            ):
                self.buses[cfg.ins.bus].send(f)

    def close(self):
        for b in self.buses.values():
            b.shutdown()


class FakeController:
    def __init__(self, behaviour="track"):
        self.calls = []
        self.behaviour = behaviour

    def step(self, t_s, x, obstacles=(), legs=None):
        self.calls.append((t_s, np.array(x), list(obstacles)))
        return ControlCommand(
            np.full(4, 2.0), np.zeros(4), 1.4, 0.0, 0, self.behaviour, 1e-3, True, np.zeros(3)
        )


class FakeZenoh:
    """The gateway's zenoh endpoints without zenoh: inboxes the test fills, the published statuses kept."""

    def __init__(self):
        self.obstacles, self.liveliness, self.commands = Inbox(), Inbox(), Inbox()
        self.statuses = []

    def publish_status(self, status):
        self.statuses.append(status)


def _rig(**gateway_kw):
    cfg = with_interface(load_can_config(), "virtual", prefix=f"gwtest{next(_ids)}")
    codec = Codec(cfg)
    plant_codec = Codec(cfg)
    scenario = load_scenario("test1")
    params = load_robot_params()
    plant = FakePlant(cfg, plant_codec, scenario)
    buses = CanBuses(cfg)
    ctrl = FakeController()
    # the raw estimator: these tests check the cycle's wiring on a fake plant whose INS and wheel speeds
    # are deliberately inconsistent (the Kalman filter has tests of its own)
    scfg = ServiceConfig(clock="lockstep", lockstep_wait_s=0.5, estimator="raw", shutdown_brake_max_s=0.3)
    gw = Gateway(scfg, cfg, codec, buses, ctrl, scenario, params, pump=plant.pump, **gateway_kw)
    sched = LockstepScheduler(cfg.control_period_s)
    return (gw, plant, ctrl, sched), lambda: (buses.shutdown(), plant.close())


@pytest.fixture
def rig():
    parts, close = _rig()
    yield parts
    close()


def _run(gw, sched, n):
    return [gw.cycle(sched.wait_next()) for _ in range(n)]


def test_start_up_enables_every_node_then_runs_the_controller(rig):
    gw, plant, ctrl, sched = rig
    modes = _run(gw, sched, 15)
    assert modes[0] is Mode.STARTING
    assert modes[-1] is Mode.RUNNING, gw.supervisor.causes
    assert all(m.state.value == "operation_enabled" for m in plant.sm.values())
    first_running = modes.index(Mode.RUNNING)
    assert first_running >= 3  # NMT start, shutdown, switch on, enable: never earlier
    assert len(ctrl.calls) == len(modes) - first_running
    t0, x0, _ = ctrl.calls[0]
    assert t0 == 0.0 and x0.shape == (10,)
    np.testing.assert_allclose(x0[:3], plant.pose, atol=1e-3)  # INS -> local frame round trip
    assert all(plant.torque[w] == pytest.approx(2.0, abs=0.01) for w in range(1, 5))
    assert frame_errors(gw) == 0


def test_ins_stops_safe_stop_then_resume_only_when_told(rig):
    gw, plant, ctrl, sched = rig
    _run(gw, sched, 15)
    plant.ins_alive = False
    modes = _run(gw, sched, 10)
    assert Mode.SAFE_STOP in modes
    k = modes.index(Mode.SAFE_STOP)
    assert k * 0.02 <= gw.cfg.timeouts.ins_s + 0.04  # stale within the timeout plus two cycles
    assert gw.supervisor.stop_reasons == ["stale:ins"]
    assert all(plant.torque[w] == pytest.approx(-1.0, abs=0.01) for w in range(1, 5))  # braking
    plant.ins_alive = True
    assert _run(gw, sched, 5)[-1] is Mode.SAFE_STOP  # cause gone, not told: stays stopped
    gw.apply_command("resume")
    assert _run(gw, sched, 2)[-1] is Mode.RUNNING


def test_drive_fault_stops_and_resume_resets_the_fault(rig):
    gw, plant, ctrl, sched = rig
    _run(gw, sched, 15)
    plant.sm[plant.codec.drive_node(2)].raise_fault(0x2310)
    modes = _run(gw, sched, 2)
    assert modes[-1] is Mode.SAFE_STOP and gw.supervisor.stop_reasons == ["fault:drive2", "not_enabled"]
    assert plant.torque[2] == 0.0  # the faulted drive applies nothing
    for w in (1, 3, 4):  # the others brake: u = -k w, k = 0.1 N m/(rad/s), w = 10 rad/s
        assert plant.torque[w] == pytest.approx(-1.0, abs=0.01)
    _run(gw, sched, 3)
    assert plant.sm[plant.codec.drive_node(2)].state.name == "FAULT"  # no reset unless told
    gw.apply_command("resume")
    modes = _run(gw, sched, 8)
    assert modes[-1] is Mode.RUNNING


def test_a_drive_that_stops_answering(rig):
    gw, plant, ctrl, sched = rig
    _run(gw, sched, 15)
    plant.silent_drive = 3
    modes = _run(gw, sched, 8)
    assert modes[-1] is Mode.SAFE_STOP
    assert set(gw.supervisor.stop_reasons) == {"stale:drive3.status", "stale:drive3.motion"}


def test_bad_frames_are_counted_and_do_not_stop_the_loop(rig):
    gw, plant, ctrl, sched = rig
    _run(gw, sched, 15)
    bus = plant.buses[plant.cfg.gateway.bus]
    good = plant.codec.encode_gateway_status("running", 0, "track")
    bad = can.Message(
        arbitration_id=good.arbitration_id,
        data=bytes([good.data[0] ^ 0xFF]) + bytes(good.data[1:]),
        is_extended_id=False,
    )
    bus.send(bad)
    bus.send(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False))
    modes = _run(gw, sched, 3)
    assert modes[-1] is Mode.RUNNING
    assert gw.codec.errors["bad_crc"] == 1 and gw.codec.errors["unknown_id"] == 1
    assert gw.codec.errors["bad_length"] == 1


def test_shutdown_brakes_in_closed_loop_then_disables(rig):
    """Shut-down brakes against the measured wheel speed (never the last MPC torque open loop) until at
    rest or shutdown_brake_max_s, then disables every node. The fake plant's wheels keep turning at
    10 rad/s, so the brake runs its full 0.3 s here."""
    gw, plant, ctrl, sched = rig
    _run(gw, sched, 15)
    assert plant.torque[1] > 0.5  # the controller was driving forward
    gw.shutdown_requested = True
    torques = []
    for _ in range(40):
        gw.cycle(sched.wait_next())
        torques.append(plant.torque[1])
        if gw.disabled:
            break
    assert gw.disabled
    k, lim = gw.cfg.brake_gain_nm_per_radps, gw.cfg.brake_torque_max_nm
    braking = [u for u in torques if u != 0.0]
    assert braking and all(abs(u - max(-lim, -k * 10.0)) < 0.01 for u in braking)  # against w = 10 rad/s
    assert 0.25 <= len(braking) * gw.period_s <= 0.4 and torques[-1] == 0.0
    assert all(m.state.value in ("ready_to_switch_on", "switch_on_disabled") for m in plant.sm.values())


def test_perception_lost_while_a_behaviour_needs_it(rig):
    gw, plant, ctrl, sched = rig
    gw.obstacles.liveliness("bitnaza/perception/alive/x", True)
    _run(gw, sched, 15)
    assert gw.supervisor.mode is Mode.RUNNING
    gw.obstacles.liveliness("bitnaza/perception/alive/x", False)
    assert _run(gw, sched, 2)[-1] is Mode.RUNNING  # plain tracking does not need perception
    ctrl.behaviour = "widen"
    modes = _run(gw, sched, 3)
    assert modes[-1] is Mode.SAFE_STOP and gw.supervisor.stop_reasons == ["perception_lost"]


def test_each_cycle_hands_one_filled_record_to_every_hook():
    records, seen = [], []
    zenoh = FakeZenoh()
    (gw, plant, ctrl, sched), close = _rig(zenoh_link=zenoh, hooks=[records.append])
    gw.add_hook(seen.append)
    try:
        modes = _run(gw, sched, 15)
        period = gw.period_s
        box = ObstacleEvent("box1", 15 * period, 12.0, 0.0, 1.6, 0.4, 0.6, "box")
        zenoh.obstacles.put(encode_obstacle_event(box))
        zenoh.obstacles.put(b"{not json")
        modes += _run(gw, sched, 2)
        modes.append(gw.cycle(CycleTick(17, 17 * period, 0.013, deadline_misses=2)))
    finally:
        close()
    assert len(records) == len(modes) == 18 and seen == records  # one record per cycle, to each hook
    assert [r.cycle for r in records] == list(range(18)) and [r.mode for r in records] == modes
    assert [r.t_s for r in records] == pytest.approx([k * period for k in range(18)])
    first = modes.index(Mode.RUNNING)
    starting, running = records[:first], records[first:]
    assert all(m is Mode.RUNNING for m in modes[first:])
    for r in starting:  # no controller step yet: the defaults, zero torque
        assert r.command is None and r.controller_t_s is None and r.behaviour == "hold" and r.gamma == 0
        assert math.isnan(r.solve_s) and r.solver_ok and np.all(np.isnan(r.tracking_error))
        assert not np.any(r.torque_nm) and r.mission_t_s == 0.0
    # the controller's steps, in order, are the running records' commands at their mission times
    assert [r.controller_t_s for r in running] == [t for t, _, _ in ctrl.calls]
    assert [r.controller_t_s for r in running] == pytest.approx([k * period for k in range(len(running))])
    for r, (_, x, _) in zip(running, ctrl.calls, strict=True):
        assert r.command is not None and r.behaviour == "track" and r.gamma == 0
        assert r.solve_s == 1e-3 and r.solver_ok and np.all(r.tracking_error == 0.0)
        np.testing.assert_array_equal(r.torque_nm, np.full(4, 2.0))
        np.testing.assert_allclose(r.x, x)  # the estimate the controller stepped on
        np.testing.assert_allclose(r.x[:3], plant.pose, atol=1e-3)
        assert r.frames == 4 * 2 + 24 + 5  # what the plant answers a SYNC: TPDOs, INSPVACMP (5 frames)
        assert r.feedback_to_command_s is not None and r.feedback_to_command_s >= 0.0
    assert [r.mission_t_s for r in running[1:]] == [r.controller_t_s for r in running[1:]]
    # the planned track (leg_ik), held by the cylinders, comes back through leg_fk
    assert running[-1].track_m == pytest.approx(1.4, abs=1e-3)
    assert running[-1].body_raise_m == pytest.approx(0.0, abs=1e-3)
    # the obstacle event put in before cycle 15 is in cycle 15's record only, the garbage as a reject
    assert records[15].accepted_obstacles == (AcceptedObstacle(box, 15 * period),)
    assert records[15].obstacle_rejects == ("not_json",)
    assert all(not r.accepted_obstacles and not r.obstacle_rejects for k, r in enumerate(records) if k != 15)
    assert ctrl.calls[-3][2] == [box]  # cycle 15's controller step saw it
    # the scheduler's tick carries lateness and deadline misses into the record and the status
    assert records[-1].late_s == 0.013 and records[-1].deadline_misses == 2
    assert records[0].deadline_misses == 0 and gw.status()["deadline_misses"] == 2
    assert zenoh.statuses and zenoh.statuses[-1]["cycle"] <= 18
    assert gw.last_record is records[-1] and gw.mode is Mode.RUNNING


# ---- CAN monitoring and per-frame guards ---------------------------------------------------------------
def test_a_second_producer_of_a_drive_tpdo_is_counted_and_stops_the_robot(rig):
    gw, plant, ctrl, sched = rig
    _run(gw, sched, 15)
    node = plant.codec.drive_node(2)
    sw = plant.sm[node].statusword()
    spoof = plant.codec.encode_drive_status(node, sw, 0.0)
    plant.after_sync.append(lambda: plant.buses[plant.cfg.drives.bus].send(spoof))
    modes = _run(gw, sched, 5)
    limit = gw.cfg.can_monitor.duplicate_limit
    assert modes[limit - 2] is Mode.RUNNING and modes[limit - 1] is Mode.SAFE_STOP  # the limit-th period
    assert gw.supervisor.stop_reasons == ["can:duplicate_producer:drive2.status"]
    st = gw.status()["can_monitor"]
    assert st["duplicate_producer"] == {"drive2.status": 5} and st["foreign_nmt"] == 0
    plant.after_sync.clear()  # the spoofer is gone: the cause leaves once its window passed, resume works
    _run(gw, sched, int(gw.cfg.can_monitor.duplicate_window_s / gw.period_s) + 1)
    gw.apply_command("resume")
    assert _run(gw, sched, 2)[-1] is Mode.RUNNING


def test_a_fault_statusword_is_not_masked_by_a_good_one_in_the_same_cycle(rig):
    gw, plant, ctrl, sched = rig
    _run(gw, sched, 15)
    node = plant.codec.drive_node(1)
    good = plant.codec.encode_drive_status(node, plant.sm[node].statusword(), 0.0)
    plant.sm[node].raise_fault(0x2310)  # the real drive reports FAULT; a spoofer follows with "enabled"
    plant.after_sync.append(lambda: plant.buses[plant.cfg.drives.bus].send(good))
    modes = _run(gw, sched, 1)
    assert modes[-1] is Mode.SAFE_STOP and "fault:drive1" in gw.supervisor.stop_reasons
    assert gw.master.masked["drive1"] == 1


def test_a_foreign_nmt_command_is_counted_and_stops_the_robot(rig):
    gw, plant, ctrl, sched = rig
    _run(gw, sched, 15)
    nmt = plant.codec.encode_nmt("stop", plant.codec.drive_node(3))
    plant.buses[plant.cfg.drives.bus].send(nmt)
    modes = _run(gw, sched, 1)
    assert modes[-1] is Mode.SAFE_STOP and "can:foreign_nmt" in gw.supervisor.stop_reasons
    assert gw.status()["can_monitor"]["foreign_nmt"] == 1
    assert gw.feedback.monitor.events[-1][1:] == ("foreign_nmt", "cmd2:node3")


def test_emcy_frames_are_counted_per_node_and_code_without_a_stop_by_default(rig):
    gw, plant, ctrl, sched = rig
    _run(gw, sched, 15)
    bus = plant.buses[plant.cfg.drives.bus]
    for _ in range(3):
        bus.send(plant.codec.encode_emcy(plant.codec.drive_node(4), 0x4310, 0x09))
    bus.send(plant.codec.encode_emcy(plant.codec.drive_node(4), 0x0000, 0x00))
    assert _run(gw, sched, 2)[-1] is Mode.RUNNING
    emcy = gw.status()["can_monitor"]["emcy"]
    assert emcy["frames"] == 3 and emcy["resets"] == 1 and emcy["by_node"] == {"drive4": 3}
    assert emcy["latest"][-1][1:] == ["drive4", "0x0000"]
    assert gw.feedback.monitor.emcy_counts[("drive4", 0x4310)] == 3


def test_a_failure_applying_one_frame_is_counted_and_the_loop_goes_on(rig):
    gw, plant, ctrl, sched = rig
    _run(gw, sched, 15)

    def broken(sample):
        raise RuntimeError("estimator bug")

    gw.estimator.on_ins = broken
    modes = _run(gw, sched, 8)
    # one INSPVACMP per cycle; once the INS is no longer awaited the last one may be read a cycle later
    failed = gw.feedback.errors["apply:ins_pva"]
    assert failed >= 7 and handling_errors(gw)["apply:ins_pva"] == failed
    assert Mode.SAFE_STOP in modes and "stale:ins" in gw.supervisor.stop_reasons  # the INS counts as lost


def test_every_command_is_logged_with_its_sender_and_inbox_drops_are_published():
    zenoh = FakeZenoh()
    zenoh.obstacles = Inbox(maxsize=2)
    (gw, plant, ctrl, sched), close = _rig(zenoh_link=zenoh)
    try:
        _run(gw, sched, 15)
        zenoh.commands.put(Received(b'{"command": "resume"}', "operator.bitnaza"))  # while running: refused
        zenoh.commands.put(Received(b"[[[", "intruder"))
        zenoh.commands.put(Received(b'{"command": "stop"}', "operator.bitnaza"))
        for _ in range(5):
            zenoh.obstacles.put(b"{}")
        zenoh.obstacles.reject("oversize")
        modes = _run(gw, sched, 2)
        zenoh.commands.put(Received(b'{"command": "resume"}', "operator.bitnaza"))
        modes += _run(gw, sched, 2)
        st = gw.status()
    finally:
        close()
    assert Mode.SAFE_STOP in modes and modes[-1] is Mode.RUNNING
    assert st["commands"]["by_sender"] == {"operator.bitnaza": 3, "intruder": 1}
    outcomes = [(sender, cmd, outcome) for _, sender, cmd, outcome in st["commands"]["latest"]]
    assert outcomes == [
        ("operator.bitnaza", "resume", "refused"),
        ("intruder", "bad", "rejected"),
        ("operator.bitnaza", "stop", "done"),
        ("operator.bitnaza", "resume", "accepted"),
    ]
    assert st["inbox_dropped"]["obstacles"] == {"full": 3, "oversize": 1}


def test_the_operator_tool_sends_with_its_sender_and_reports_the_outcome(capsys):
    """``hil-gateway command`` over real zenoh into a running gateway: stop, then resume, by one sender."""
    import socket
    import threading
    import time

    from hil_gateway.cli import main
    from hil_gateway.perception.zenoh_link import GatewayZenoh, load_config

    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    link = GatewayZenoh.open(load_config(listen=[f"tcp/127.0.0.1:{port}"], connect=[]))
    (gw, plant, ctrl, sched), close = _rig(zenoh_link=link)
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            gw.cycle(sched.wait_next())
            time.sleep(0.01)

    th = threading.Thread(target=loop, daemon=True)
    try:
        _run(gw, sched, 15)
        th.start()
        ep = f"tcp/127.0.0.1:{port}"
        assert main(["command", "stop", "--connect", ep, "--sender", "operator.test", "--wait-s", "5"]) == 0
        assert "stop from 'operator.test': done" in capsys.readouterr().out
        assert main(["command", "resume", "--connect", ep, "--sender", "operator.test", "--wait-s", "5"]) == 0
        assert "resume from 'operator.test': accepted" in capsys.readouterr().out
    finally:
        stop.set()
        th.join(timeout=5)
        close()
        link.close()
    assert gw.intake.command_log.by_sender == {"operator.test": 2}


def test_a_leg_without_a_pose_holds_its_cylinder_targets_and_is_counted(rig):
    gw, _plant, _ctrl, _sched = rig
    sender = gw.commands

    def cmd(steering):
        return ControlCommand(
            motor_torque_nm=np.zeros(4),
            steering_rad=np.asarray(steering, float),
            track_m=1.6,
            body_raise_m=0.1,
            gamma=1,
            behaviour="widen",
            solve_s=0.0,
            solver_ok=True,
            tracking_error=np.zeros(3),
        )

    measured = np.zeros((4, 6))
    sender.plan(cmd([0.1, -0.1, 0.05, -0.05]), measured)
    first = sender.cyl_target_m.copy()
    assert np.all(np.isfinite(first)) and np.any(first != 0.0)
    assert sender.errors["leg_ik"] == 0
    sender.plan(cmd([0.0, math.nan, 0.0, 0.0]), measured)  # leg 2 has no pose: it holds
    second = sender.cyl_target_m
    np.testing.assert_array_equal(second[1], first[1])
    assert not np.allclose(second[0], first[0])  # the other legs follow the new steering
    assert sender.errors["leg_ik"] == 1


def test_the_perception_clock_is_read_once_a_cycle_and_every_step_sees_that_reading():
    """Realtime, the perception clock is Unix time (a system call in User-Mode Linux): one reading per
    cycle, used by the obstacle intake, the controller's visible obstacles and the record."""
    readings = []

    def clock(tick):
        readings.append(tick.t_s)
        return 1000.0 + tick.t_s

    zenoh = FakeZenoh()
    records = []
    (gw, plant, ctrl, sched), close = _rig(zenoh_link=zenoh, perception_clock=clock, hooks=[records.append])
    try:
        _run(gw, sched, 15)
        # stamped at the perception clock of cycle 15: accepted there, and seen by its controller step
        box = ObstacleEvent("box1", 1000.0 + 15 * gw.period_s, 12.0, 0.0, 1.6, 0.4, 0.6, "box")
        zenoh.obstacles.put(encode_obstacle_event(box))
        _run(gw, sched, 3)
    finally:
        close()
    assert readings == pytest.approx([k * gw.period_s for k in range(18)])  # once per cycle
    assert [r.perception_clock_s for r in records] == pytest.approx([1000.0 + t for t in readings])
    assert records[15].accepted_obstacles == (AcceptedObstacle(box, 1000.0 + 15 * gw.period_s),)
    assert ctrl.calls[-3][2] == [box]
