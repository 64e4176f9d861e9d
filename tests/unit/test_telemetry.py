"""Run telemetry: the demo's DIR/telemetry.mcap read back with the mcap reader (every topic, messages valid
against their JSON schemas, a pose of finite numbers near the scenario origin), the wide CSV for
PlotJuggler from the same records, ``decode -o out.mcap``, and the hook's behaviour on its own."""

from __future__ import annotations

import csv
import json
import math

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from hil_gateway.cli import main
from hil_gateway.hil.demo import TRACE_NAME, DemoOptions, run_demo
from hil_gateway.service.record import CycleRecord
from hil_gateway.service.supervisor import Mode
from hil_gateway.traces.mcap_writer import SCHEMAS, TOPICS
from hil_gateway.traces.telemetry import CSV_NAME, MCAP_NAME, Telemetry, signal_columns
from hil_gateway.world.scenario import load_scenario


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A short embedded test4 demo whose perception reports both obstacles from the start."""
    out = tmp_path_factory.mktemp("telemetry_demo")
    res = run_demo(
        DemoOptions(scenario="test4", out=out, duration_s=1.0, plots=False, perception_range_m=100.0)
    )
    return out, res


def _messages(path):
    """{topic: [(schema name, schema encoding, channel encoding, log_time ns, decoded JSON)]}."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages():
            row = (schema.name, schema.encoding, channel.message_encoding, msg.log_time, json.loads(msg.data))
            out.setdefault(channel.topic, []).append(row)
    return out


def test_demo_mcap_has_every_topic_with_valid_messages(demo):
    out, res = demo
    assert res.metrics["telemetry"]["errors"] == {} and res.metrics["telemetry"]["dropped"] == 0
    msgs = _messages(out / MCAP_NAME)
    assert set(msgs) == set(TOPICS)
    for topic, rows in msgs.items():
        assert rows, topic
        for name, schema_enc, msg_enc, _t, data in rows:
            assert (name, schema_enc, msg_enc) == (TOPICS[topic], "jsonschema", "json")
            jsonschema.validate(data, SCHEMAS[name])
    n = res.metrics["telemetry"]["records"]
    assert n == len(res.cycle_log.t_s) > 40
    for per_cycle in ("/wheels/torque", "/legs/cylinders", "/control/event", "/bus/health"):
        assert len(msgs[per_cycle]) == n, per_cycle


def test_demo_pose_is_finite_and_where_the_robot_is(demo):
    out, res = demo
    msgs = _messages(out / MCAP_NAME)
    scenario = load_scenario("test4")
    lat0, lon0, _h0 = scenario.origin
    fix = msgs["/pose/fix"][-1][4]
    assert all(math.isfinite(fix[k]) for k in ("latitude", "longitude", "altitude", "heading"))
    # a robot within 50 m of the origin: within 5e-4 deg of it
    assert abs(fix["latitude"] - lat0) < 5e-4 and abs(fix["longitude"] - lon0) < 5e-4
    tf = msgs["/tf"][-1][4]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "base_link")
    q = tf["rotation"]
    assert math.isclose(sum(q[k] ** 2 for k in "xyzw"), 1.0, rel_tol=1e-9)
    x_last = res.cycle_log.x[-1]
    assert tf["translation"]["x"] == pytest.approx(x_last[0]) and tf["translation"]["y"] == pytest.approx(
        x_last[1]
    )
    # the robot drives east along Line 2: the heading is about 90 deg clockwise from north
    assert fix["heading"] == pytest.approx(math.pi / 2, abs=0.1)


def test_demo_obstacles_and_plant_signals(demo):
    out, _res = demo
    msgs = _messages(out / MCAP_NAME)
    scenario = load_scenario("test4")
    sizes = {o.id: (o.length_m, o.width_m, o.height_m) for o in scenario.obstacles}
    seen = {}
    for *_, data in msgs["/obstacles"]:
        for ent in data["entities"]:
            (cube,) = ent["cubes"]
            seen[ent["id"]] = (cube["size"]["x"], cube["size"]["y"], cube["size"]["z"])
            assert all(math.isfinite(v) for v in cube["pose"]["position"].values())
    assert set(seen) == set(sizes)  # both perceived obstacles, with their dimensions
    for oid, size in sizes.items():
        assert seen[oid] == pytest.approx(size), oid
    (truth,) = msgs["/world/obstacles"]
    assert {e["id"] for e in truth[4]["entities"]} == set(sizes)
    (path,) = msgs["/world/path"]
    points = path[4]["entities"][0]["lines"][0]["points"]
    assert len(points) > 100 and points[-1]["x"] > points[0]["x"]
    cyl = msgs["/legs/cylinders"][-1][4]
    for g in range(1, 5):
        # elongations from the nominal pose (leg_ik), m: known and small while driving straight
        for key in ("target_m", "position_m"):
            values = cyl[f"leg{g}"][key]
            assert len(values) == 6 and all(v is not None and abs(v) < 0.2 for v in values), (g, key)
    health = [m[4] for m in msgs["/bus/health"]]
    assert sum(h["frames"] for h in health) > 1000 and health[-1]["frame_errors_total"] == 0
    assert any(m[4]["solve_ms"] is not None and m[4]["solve_ms"] > 0 for m in msgs["/control/solve_time"])


def test_demo_wide_csv_has_one_row_per_cycle(demo):
    out, res = demo
    with open(out / CSV_NAME, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == signal_columns()
    assert len(rows) == res.metrics["telemetry"]["records"]
    t = np.array([float(r["t_s"]) for r in rows])
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(t, res.cycle_log.t_s)
    torque = np.array([[float(r[f"torque_w{w}_nm"]) for w in range(1, 5)] for r in rows])
    np.testing.assert_allclose(torque, np.array(res.cycle_log.u_nm))
    running = [r for r in rows if r["mode"] == "running"]
    assert running and all(r["leg1_cyl1_position_m"] != "" for r in running)
    # the MCAP carries the same cycles: its torque messages at the same times
    mc = _messages(out / MCAP_NAME)["/wheels/torque"]
    np.testing.assert_allclose([m[3] * 1e-9 for m in mc], t, atol=1e-9)


def test_decode_writes_an_mcap_of_the_decoded_messages(demo, tmp_path, capsys):
    out, _res = demo
    target = tmp_path / "decoded.mcap"
    assert main(["decode", str(out / TRACE_NAME), "-o", str(target), "--progress", "never"]) == 0
    printed = capsys.readouterr().out
    decoded = int(printed.split(" messages decoded")[0].rsplit(" ", 1)[1])
    msgs = _messages(target)
    assert sum(len(v) for v in msgs.values()) == decoded > 1000
    assert any(t.startswith("/can/drive/drive1/") for t in msgs)
    assert any(t.startswith("/can/leg/leg2.cyl3/") for t in msgs)
    ins = [t for t in msgs if t.endswith("/ins_pva")]
    assert ins, sorted(msgs)
    lat = [m[4]["latitude_deg"] for m in msgs[ins[0]]]
    assert all(math.isfinite(v) for v in lat)


def _records(n: int):
    """Cycle records as a gateway before its first INS frame and then running makes them."""
    recs = [CycleRecord(cycle=0, t_s=0.0, mode=Mode.STARTING)]
    for k in range(1, n):
        x = np.zeros(10)
        x[0], x[3] = 0.1 * k, 1.0
        recs.append(
            CycleRecord(
                cycle=k,
                t_s=0.02 * k,
                mode=Mode.RUNNING,
                mission_t_s=0.02 * (k - 1),
                x=x,
                torque_nm=np.full(4, 0.5 * k),
                cylinder_target_m=np.full((4, 6), 0.3),
                cylinder_position_m=np.full((4, 6), 0.31),
                frame_errors={"bad_crc": k // 3},
                frames=70,
            )
        )
    return recs


@pytest.mark.parametrize("background", [False, True], ids=["in-hook", "thread"])
def test_telemetry_hook_on_its_own(tmp_path, background):
    scenario = load_scenario("test1")
    tel = Telemetry(tmp_path, scenario, background=background)
    recs = _records(30)
    for rec in recs:
        tel(rec)
    tel.close()
    tel.close()  # idempotent
    assert tel.summary() == {"mcap": MCAP_NAME, "csv": CSV_NAME, "records": 30, "dropped": 0, "errors": {}}
    msgs = _messages(tmp_path / MCAP_NAME)
    assert len(msgs["/pose/fix"]) == 29  # none before the first INS frame (nan estimate)
    first = msgs["/pose/estimate"][0][4]
    assert first["x_m"] is None and first["wheel_speed_radps"] == [None] * 4  # nan -> null, valid JSON
    assert msgs["/bus/health"][-1][4]["frame_errors"] == {"bad_crc": 29 // 3}
    with open(tmp_path / CSV_NAME, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 30 and rows[0]["x_X_m"] == "" and float(rows[-1]["x_X_m"]) == pytest.approx(2.9)
    assert float(rows[-1]["leg4_cyl6_position_m"]) == pytest.approx(0.31)


def test_run_out_that_cannot_be_a_folder_is_a_clear_error(tmp_path, capsys):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    argv = ["run", "--bus", "virtual", "--no-zenoh", "--duration-s", "0.1", "--out", str(not_a_dir)]
    assert main(argv) == 2
    assert "telemetry" in capsys.readouterr().err
