"""On a recorded demo run: the trace decodes to what the run logged; replay-check passes with the same
controller and fails (exit 1) when a controller weight is changed."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

from hil_gateway.cli import main

DEMO_MISSION_S = 1.1  # mission time of the recorded demo, s: start-up plus >= 50 controller cycles (the
# mission starts where the reference meets the estimated robot, slightly after t = 0)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """hil-gateway demo (embedded default: virtual bus, lockstep, zenoh on loopback) of test1, recorded."""
    from hil_gateway.hil.demo import DemoOptions, run_demo

    out = tmp_path_factory.mktemp("demo")
    res = run_demo(DemoOptions(scenario="test1", out=out, duration_s=DEMO_MISSION_S, plots=False))
    assert (out / "can_trace.log").is_file() and (out / "metrics.json").is_file()
    return out, res


def test_demo_trace_decodes_to_the_commands_the_run_logged(demo_run, tmp_path):
    out, res = demo_run
    csv_path = tmp_path / "demo.csv"
    assert (
        main(["decode", str(out / "can_trace.log"), "-o", str(csv_path), "--progress", "never", "--strict"])
        == 0
    )
    rows = list(csv.DictReader(open(csv_path, newline="")))
    torques = [float(r["value"]) for r in rows if r["kind"] == "drive_command" and r["signal"] == "torque_nm"]
    devices = [r["device"] for r in rows if r["kind"] == "drive_command" and r["signal"] == "torque_nm"]
    gammas = [int(r["value"]) for r in rows if r["kind"] == "gateway_status" and r["signal"] == "gamma"]
    log = res.cycle_log
    n = len(log.u_nm)
    assert n > 40 and len(torques) == 4 * n and len(gammas) == n
    assert devices[:4] == ["drive1", "drive2", "drive3", "drive4"]
    sent = np.asarray(torques).reshape(n, 4)
    logged = np.asarray(log.u_nm)
    # the frames carry the logged torque within half a quantization step (1 per mille of 5 N m)
    assert np.max(np.abs(sent - logged)) <= 0.5 * 5.0 / 1000 + 1e-9
    assert np.max(np.abs(logged)) > 0.05  # the controller did command something
    assert gammas == [int(g) for g in log.gamma]


def _replay(trace, *extra, json_out=None):
    argv = ["replay-check", str(trace), "--progress", "never", *extra]
    if json_out is not None:
        argv += ["--json", str(json_out)]
    return main(argv)


def test_replay_check_passes_with_the_same_controller(demo_run, tmp_path, capsys):
    out, _ = demo_run
    rc = _replay(out / "can_trace.log", json_out=tmp_path / "same.json")
    text = capsys.readouterr().out
    assert rc == 0, text
    result = json.loads((tmp_path / "same.json").read_text())
    assert result["failed"] is False and result["cycles"] >= 50
    torque = {k: v for k, v in result["signals"].items() if k.endswith("torque_nm")}
    assert len(torque) == 4 and all(v["compared"] >= 50 and v["max_abs"] == 0.0 for v in torque.values())
    assert "replayed commands match" in text


@pytest.mark.parametrize("weight", ["r_u=20.0", "q_pos=4.0"])
def test_replay_check_fails_when_a_controller_weight_is_changed(demo_run, tmp_path, capsys, weight):
    out, _ = demo_run
    rc = _replay(out / "can_trace.log", "--set", weight, json_out=tmp_path / "changed.json")
    text = capsys.readouterr()
    assert rc == 1, text.out
    result = json.loads((tmp_path / "changed.json").read_text())
    worst = max(v["max_abs"] for k, v in result["signals"].items() if k.endswith("torque_nm"))
    assert worst > 0.0075  # beyond the default tolerance (1.5 torque steps)
    assert "FAIL drive" in text.out and "differ from the recorded ones" in text.err


def test_replay_check_rejects_bad_input(demo_run, tmp_path, capsys):
    out, _ = demo_run
    lone = tmp_path / "lone.log"
    shutil.copy(out / "can_trace.log", lone)  # no metrics.json next to it: the scenario is unknown
    assert _replay(lone) == 2
    assert "give --scenario" in capsys.readouterr().err
    assert _replay(out / "can_trace.log", "--set", "no_such_weight=1") == 2
    assert "no such controller option" in capsys.readouterr().err
    not_a_run = tmp_path / "x.log"
    not_a_run.write_text("(1.000000) drive 181#37120000\n")
    assert _replay(not_a_run, "--scenario", "test1") == 2
    assert "no SYNC" in capsys.readouterr().err


# ---- a run in which the controller reacted to an obstacle (obstacle events recorded next to the trace) ----

# test4: box1 (1.6 m wide) at s = 12 m, detected 10 m ahead: the first event is accepted at about 1.8 s,
# the controller widens (Gamma 1) from about 6.5 s of mission time; 7 s leaves about 30 widening cycles
OBSTACLE_MISSION_S = 7.0


@pytest.fixture(scope="module")
def obstacle_run(tmp_path_factory):
    """hil-gateway demo of test4 (embedded default), recorded with its accepted obstacle events."""
    from hil_gateway.hil.demo import DemoOptions, run_demo
    from hil_gateway.traces.obstacle_log import EVENTS_NAME

    out = tmp_path_factory.mktemp("demo4")
    res = run_demo(DemoOptions(scenario="test4", out=out, duration_s=OBSTACLE_MISSION_S, plots=False))
    assert (out / "can_trace.log").is_file() and (out / EVENTS_NAME).is_file()
    return out, res


def test_demo_records_every_accepted_obstacle_event(obstacle_run):
    from hil_gateway.traces.obstacle_log import EVENTS_NAME, read_obstacle_events

    out, res = obstacle_run
    gw = res.gateway
    events = read_obstacle_events(out / EVENTS_NAME)
    assert gw.obstacles.accepted > 0 and len(events) == gw.obstacles.accepted
    assert res.metrics["obstacle_events_recorded"] == len(events)
    assert {json.loads(e.payload)["id"] for e in events} == {"box1"}
    cycles = [e.cycle for e in events]
    assert cycles == sorted(cycles) and cycles[0] > 0
    # lockstep: the perception clock is the gateway clock, k * period
    assert all(e.clock_s == e.t_s for e in events)
    assert all(abs(e.t_s - e.cycle * gw.period_s) < 1e-9 for e in events)
    # the controller reacted while running: it widened (Gamma 1) in the recorded window
    widen = [
        k
        for k, (g, m) in enumerate(zip(res.cycle_log.gamma, res.cycle_log.mode, strict=True))
        if g == 1 and m == "running"
    ]
    assert len(widen) >= 10 and widen[0] > cycles[0]
    assert "widen" in {res.cycle_log.behaviour[k] for k in widen}


def _signals(path):
    return json.loads(path.read_text())


def test_replay_check_with_recorded_obstacle_events_passes(obstacle_run, tmp_path, capsys):
    out, res = obstacle_run
    rc = _replay(out / "can_trace.log", json_out=tmp_path / "ev.json")  # events file auto-detected
    text = capsys.readouterr().out
    assert rc == 0, text
    result = _signals(tmp_path / "ev.json")
    ev = result["obstacle_events"]
    assert ev["file"].endswith("obstacle_events.jsonl") and ev["fed"] > 0
    assert ev["accepted"] == ev["fed"] and ev["rejected"] == {}
    sig = result["signals"]
    assert sig["gateway.gamma"]["mismatches"] == 0 and sig["gateway.gamma"]["compared"] > 300
    assert all(v["max_abs"] == 0.0 for k, v in sig.items() if k.endswith(("torque_nm", "position_m")))
    # the compared (running) cycles contain the widening, and Gamma matched in each: the replay widened too
    gammas_running = [
        g for g, m in zip(res.cycle_log.gamma, res.cycle_log.mode, strict=True) if m == "running"
    ]
    assert sum(1 for g in gammas_running if g == 1) >= 10


def test_replay_check_without_the_obstacle_events_diverges(obstacle_run, tmp_path, capsys):
    out, _ = obstacle_run
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("can_trace.log", "metrics.json"):  # the old way: the trace without the events file
        shutil.copy(out / name, bare / name)
    rc = _replay(bare / "can_trace.log", json_out=tmp_path / "bare.json")
    text = capsys.readouterr()
    assert rc == 1, text.out
    result = _signals(tmp_path / "bare.json")
    assert result["obstacle_events"]["fed"] == 0
    assert result["signals"]["gateway.gamma"]["mismatches"] >= 10
    assert "FAIL gateway.gamma" in text.out and "no events file is replayed" in text.out
    # --no-events next to the file does the same; --events FILE finds the file elsewhere
    assert _replay(out / "can_trace.log", "--no-events") == 1
    capsys.readouterr()
    assert _replay(bare / "can_trace.log", "--events", str(out / "obstacle_events.jsonl")) == 0


def test_replay_check_with_obstacle_events_fails_when_a_weight_is_changed(obstacle_run, tmp_path, capsys):
    out, _ = obstacle_run
    rc = _replay(out / "can_trace.log", "--set", "r_u=20.0", json_out=tmp_path / "w.json")
    text = capsys.readouterr()
    assert rc == 1, text.out
    result = _signals(tmp_path / "w.json")
    assert result["obstacle_events"]["fed"] > 0
    worst = max(v["max_abs"] for k, v in result["signals"].items() if k.endswith("torque_nm"))
    assert worst > 0.0075


def test_replay_check_rejects_a_bad_events_file(obstacle_run, tmp_path, capsys):
    out, _ = obstacle_run
    lines = (out / "obstacle_events.jsonl").read_text().splitlines()
    bad = json.loads(lines[0])
    bad["event"]["width_m"] = -1.0
    path = tmp_path / "bad.jsonl"
    path.write_text("\n".join([lines[1], json.dumps(bad)]) + "\n")
    assert _replay(out / "can_trace.log", "--events", str(path)) == 2
    err = capsys.readouterr().err
    assert "line 2" in err and "out_of_range" in err
    path.write_text('{"cycle": -3, "event": {}}\n')
    assert _replay(out / "can_trace.log", "--events", str(path)) == 2
    assert "'cycle' must be an integer" in capsys.readouterr().err
    assert _replay(out / "can_trace.log", "--events", str(tmp_path / "missing.jsonl")) == 2
    assert "no such file" in capsys.readouterr().err


def test_obstacle_event_log_round_trip(tmp_path):
    """Accepted events only are written (with the cycle they enter the controller), read back, replayed."""
    from hil_gateway.perception.obstacles import ObstacleTable
    from hil_gateway.perception.schema import encode_obstacle_event, parse_obstacle_event
    from hil_gateway.service.record import AcceptedObstacle, CycleRecord
    from hil_gateway.service.supervisor import Mode
    from hil_gateway.traces.obstacle_log import ObstacleEventLog, ReplayPerception, read_obstacle_events
    from hil_gateway.world.obstacles import ObstacleEvent

    log = ObstacleEventLog(tmp_path / "ev.jsonl")
    accepted: list[AcceptedObstacle] = []
    table = ObstacleTable(on_accept=lambda ev, clock_s: accepted.append(AcceptedObstacle(ev, clock_s)))

    def record():  # the record of cycle index 4 (as the gateway makes it), with what was accepted
        rec = CycleRecord(
            cycle=4, t_s=0.08, mode=Mode.RUNNING, mission_t_s=0.04, accepted_obstacles=tuple(accepted)
        )
        accepted.clear()
        return rec

    good = ObstacleEvent("box1", 0.05, 12.0, 0.25, 1.6, 0.4, 0.6, "box")
    stale = ObstacleEvent("box2", -5.0, 20.0, 0.0, 1.0, 0.4, 0.6, "box")
    table.ingest([encode_obstacle_event(good), b"{not json", encode_obstacle_event(stale)], 0.08)
    log(record())
    assert table.accepted == 1 and log.written == 1
    events = read_obstacle_events(tmp_path / "ev.jsonl")
    assert [(e.cycle, e.t_s, e.mission_t_s, e.clock_s) for e in events] == [(4, 0.08, 0.04, 0.08)]
    assert parse_obstacle_event(events[0].payload, 0.08) == good
    rp = ReplayPerception(events)
    rp.load(3)
    assert rp.obstacles.drain() == [] and rp.fed == 0
    rp.load(4)
    assert rp.obstacles.drain() == [events[0].payload] and rp.fed == 1
    log.close()
    table.ingest([encode_obstacle_event(good)], 0.08)
    log(record())  # a closed log counts, never raises
    assert log.errors["closed"] == 1 and table.accepted == 2
