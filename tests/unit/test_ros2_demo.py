"""The embedded demo seen from ROS 2: a zenoh peer on loopback (scouting off) subscribed to the keys
zenoh-bridge-ros2dds uses for the gateway's ROS 2 topics receives CDR Odometry, MarkerArray and
DiagnosticArray samples, decoded here with rosbags (a ROS-free CDR library)."""

from __future__ import annotations

import math
import threading

import numpy as np
from rosbags.typesys import Stores, get_typestore

from hil_gateway.hil.demo import DemoOptions, free_tcp_port, run_demo
from hil_gateway.perception.ros2_topics import TOPIC_DIAGNOSTICS, TOPIC_OBSTACLES, TOPIC_ODOMETRY, TOPICS
from hil_gateway.perception.zenoh_link import load_config


def test_demo_publishes_ros2_odometry_obstacles_and_diagnostics(tmp_path):
    import zenoh

    ts = get_typestore(Stores.ROS2_HUMBLE)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    got: dict[str, list[bytes]] = {t: [] for t in TOPICS}
    lock = threading.Lock()
    with zenoh.open(load_config(listen=[endpoint], connect=[])) as sess:

        def keep(topic):
            def cb(sample):
                with lock:
                    got[topic].append(sample.payload.to_bytes())

            return cb

        # ros2_prefix "" (the shipped gateway.toml): the topic name without its leading slash
        subs = [sess.declare_subscriber(topic[1:], keep(topic)) for topic in TOPICS]
        res = run_demo(
            DemoOptions(
                scenario="test4",
                out=tmp_path,
                duration_s=1.0,
                plots=False,
                trace=False,
                telemetry=False,
                perception_range_m=100.0,
                zenoh_connect=[endpoint],
            )
        )
        for s in subs:
            s.undeclare()
    with lock:
        odoms = [ts.deserialize_cdr(b, TOPICS[TOPIC_ODOMETRY]) for b in got[TOPIC_ODOMETRY]]
        arrays = [ts.deserialize_cdr(b, TOPICS[TOPIC_OBSTACLES]) for b in got[TOPIC_OBSTACLES]]
        diags = [ts.deserialize_cdr(b, TOPICS[TOPIC_DIAGNOSTICS]) for b in got[TOPIC_DIAGNOSTICS]]
    log = res.cycle_log
    by_t = {round(t, 6): x for t, x in zip(log.t_s, log.x, strict=True)}
    assert len(odoms) >= 40  # 1 s of mission at 20 ms plus start-up and shutdown, one per cycle
    start = res.gateway.scenario.path.pose_at(0.0)
    for o in odoms:
        assert o.header.frame_id == "map" and o.child_frame_id == "base_link"
        t = o.header.stamp.sec + o.header.stamp.nanosec * 1e-9  # lockstep: the cycle clock
        x = by_t[round(t, 6)]  # the estimate of the cycle that sent it
        p, q = o.pose.pose.position, o.pose.pose.orientation
        yaw = 2.0 * math.atan2(q.z, q.w)
        vals = [p.x, p.y, yaw, o.twist.twist.linear.x, o.twist.twist.linear.y, o.twist.twist.angular.z]
        assert all(math.isfinite(v) for v in vals)
        assert np.allclose(vals[:2], x[:2]) and abs(math.remainder(yaw - x[2], 2 * math.pi)) < 1e-9
        assert np.allclose(vals[3:], x[3:6])
        assert math.hypot(p.x - start[0], p.y - start[1]) < 5.0  # 1 s from the start of the path
        C = np.asarray(o.pose.covariance).reshape(6, 6)
        assert 0.0 < C[0, 0] < 1.0 and 0.0 < C[5, 5] < 1.0  # the Kalman filter's P
    assert odoms[-1].twist.twist.linear.x > 0.1 or max(o.twist.twist.linear.x for o in odoms) > 0.1
    # the obstacles perception reported, as cubes where the scenario has them
    assert res.gateway.obstacles.accepted > 0 and arrays
    cubes = {m.text: m for a in arrays for m in a.markers}
    assert "box box1" in cubes
    box = cubes["box box1"]
    ob = next(o for o in res.gateway.scenario.obstacles if o.id == "box1")
    X, Y, _ = res.gateway.scenario.path.pose_at(ob.s_m + 0.5 * ob.length_m)
    assert box.type == box.CUBE and box.header.frame_id == "map"
    assert math.hypot(box.pose.position.x - X, box.pose.position.y - Y) < 0.5
    assert math.isclose(box.scale.y, ob.width_m, rel_tol=0.05)
    # the status as diagnostics, at the status period
    assert diags and all(d.status[0].name == "hil_gateway: gateway" for d in diags)
    modes = {kv.value for d in diags for kv in d.status[0].values if kv.key == "mode"}
    assert "running" in modes
    assert any(d.status[0].level == 0 for d in diags)
