"""ROS 2 messages of the gateway: our CDR encoder read back field by field by rosbags' ROS-free CDR
deserializer (rosbags.typesys, Humble and Jazzy message definitions), the zenoh-bridge-ros2dds key
mapping, the [zenoh] ros2 settings, and the conversions from the gateway's estimate and status."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from hil_gateway.perception.ros2_cdr import (
    DIAG_ERROR,
    DIAG_OK,
    DIAG_WARN,
    ENCAPSULATION_CDR_LE,
    MARKER_CUBE,
    TYPE_DIAGNOSTIC_ARRAY,
    TYPE_MARKER_ARRAY,
    TYPE_ODOMETRY,
    DiagnosticStatus,
    Marker,
    Odometry,
    encode_diagnostic_array,
    encode_marker_array,
    encode_odometry,
    time_msg,
)
from hil_gateway.perception.ros2_topics import TOPICS, Ros2Config, Ros2ConfigError, ros2_key
from hil_gateway.service.config import ServiceConfigError, service_config_from_dict
from hil_gateway.service.record import AcceptedObstacle
from hil_gateway.service.ros2 import (
    RAW_POSE_STD,
    UNKNOWN_VARIANCE,
    diagnostic_status,
    marker_id,
    obstacle_markers,
    odometry,
    planar_covariance,
)
from hil_gateway.world.obstacles import ObstacleEvent
from hil_gateway.world.scenario import load_scenario

STORES = [Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY]


@pytest.fixture(params=STORES, ids=lambda s: s.name)
def typestore(request):
    return get_typestore(request.param)


def _decode(typestore, data: bytes, msgtype: str):
    """rosbags' decoding; it must also re-serialize to exactly our bytes (same padding, no trailing)."""
    assert data[:4] == ENCAPSULATION_CDR_LE
    msg = typestore.deserialize_cdr(data, msgtype)
    assert typestore.serialize_cdr(msg, msgtype) == data
    return msg


def _stamp(h) -> float:
    return h.stamp.sec + h.stamp.nanosec * 1e-9


def test_odometry_decodes_field_by_field(typestore):
    cov_p = tuple(0.01 * i for i in range(36))
    cov_t = tuple(-0.5 * i for i in range(36))
    m = Odometry(1234.56789, "map", "base_link", 3.25, -1.5, 2.9, 1.2, -0.04, 0.31, cov_p, cov_t)
    d = _decode(typestore, encode_odometry(m), TYPE_ODOMETRY)
    assert (d.header.stamp.sec, d.header.stamp.nanosec) == (1234, 567890000)
    assert d.header.frame_id == "map" and d.child_frame_id == "base_link"
    p, q = d.pose.pose.position, d.pose.pose.orientation
    assert (p.x, p.y, p.z) == (3.25, -1.5, 0.0)
    assert (q.x, q.y) == (0.0, 0.0) and math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0)
    assert math.isclose(2.0 * math.atan2(q.z, q.w), 2.9)
    assert list(d.pose.covariance) == list(cov_p)
    lin, ang = d.twist.twist.linear, d.twist.twist.angular
    assert (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z) == (1.2, -0.04, 0.0, 0.0, 0.0, 0.31)
    assert list(d.twist.covariance) == list(cov_t)


def test_odometry_odd_string_lengths_keep_the_doubles_aligned(typestore):
    # frame ids of 1..9 characters move every float64 after them; the decoder finds them all
    for n in range(1, 10):
        m = Odometry(0.5, "f" * n, "c" * (10 - n), 1.0, 2.0, -0.5, 0.1, 0.2, 0.3)
        d = _decode(typestore, encode_odometry(m), TYPE_ODOMETRY)
        assert d.header.frame_id == "f" * n and d.child_frame_id == "c" * (10 - n)
        assert (d.pose.pose.position.x, d.twist.twist.angular.z) == (1.0, 0.3)


def test_diagnostic_array_decodes_field_by_field(typestore):
    st = [
        DiagnosticStatus(
            DIAG_ERROR, "hil_gateway: gateway", "safe_stop: stale:ins", "bitnaza", (("a", "1"),)
        ),
        DiagnosticStatus(DIAG_OK, "second", "", "", (("k", "v"), ("empty", ""), ("utf8", "Grüße ✓"))),
        DiagnosticStatus(DIAG_WARN, "none", "m", "h"),
    ]
    d = _decode(typestore, encode_diagnostic_array(7.25, "", st), TYPE_DIAGNOSTIC_ARRAY)
    assert _stamp(d.header) == 7.25 and d.header.frame_id == ""
    assert len(d.status) == 3
    for got, want in zip(d.status, st, strict=True):
        assert (got.level, got.name, got.message, got.hardware_id) == (
            want.level,
            want.name,
            want.message,
            want.hardware_id,
        )
        assert [(kv.key, kv.value) for kv in got.values] == list(want.values)


def test_marker_array_decodes_field_by_field(typestore):
    ms = [
        Marker(
            10.5,
            "map",
            "obstacles",
            123456,
            x_m=12.0,
            y_m=-0.5,
            z_m=0.2,
            yaw_rad=0.7,
            scale_m=(0.3, 1.6, 0.4),
            rgba=(1.0, 0.25, 0.5, 0.75),
            lifetime_s=1.5,
            text="box box1",
        ),
        Marker(11.0, "odom", "x", 2, frame_locked=True),
    ]
    d = _decode(typestore, encode_marker_array(ms), TYPE_MARKER_ARRAY)
    assert len(d.markers) == 2
    a = d.markers[0]
    assert _stamp(a.header) == 10.5 and a.header.frame_id == "map"
    assert (a.ns, a.id, a.type, a.action) == ("obstacles", 123456, a.CUBE, a.ADD)
    p, q = a.pose.position, a.pose.orientation
    assert (p.x, p.y, p.z) == (12.0, -0.5, 0.2) and math.isclose(2.0 * math.atan2(q.z, q.w), 0.7)
    assert (a.scale.x, a.scale.y, a.scale.z) == (0.3, 1.6, 0.4)
    assert (a.color.r, a.color.g, a.color.b, a.color.a) == (1.0, 0.25, 0.5, 0.75)  # exact in float32
    assert (a.lifetime.sec, a.lifetime.nanosec) == (1, 500_000_000)
    assert a.frame_locked is False and a.text == "box box1"
    assert len(a.points) == 0 and len(a.colors) == 0 and len(a.uv_coordinates) == 0
    assert a.mesh_resource == "" and a.texture_resource == "" and a.mesh_use_embedded_materials is False
    b = d.markers[1]
    assert b.header.frame_id == "odom" and b.frame_locked is True and (b.scale.x, b.color.a) == (1.0, 1.0)
    empty = _decode(typestore, encode_marker_array([]), TYPE_MARKER_ARRAY)
    assert len(empty.markers) == 0


def test_time_msg():
    assert time_msg(1.5) == (1, 500_000_000)
    assert time_msg(2.9999999999) == (3, 0)
    assert time_msg(-1.0) == (0, 0) and time_msg(math.nan) == (0, 0)


def test_strings_with_nul_are_refused():
    with pytest.raises(ValueError):
        encode_diagnostic_array(0.0, "a\x00b", [])


# ---- topics, keys, configuration --------------------------------------------------------------------
def test_bridge_key_mapping():
    # zenoh-bridge-ros2dds: the topic name without its leading '/', under the bridge's namespace
    assert ros2_key("/bitnaza/odom") == "bitnaza/odom"
    assert ros2_key("/diagnostics", "bot1") == "bot1/diagnostics"
    assert Ros2Config(prefix="fleet/bot1").key("/bitnaza/obstacles") == "fleet/bot1/bitnaza/obstacles"
    for bad in ("odom", "/a/", "/a//b"):
        with pytest.raises(ValueError):
            ros2_key(bad)
    assert set(TOPICS.values()) == {TYPE_ODOMETRY, TYPE_DIAGNOSTIC_ARRAY, TYPE_MARKER_ARRAY}


def test_zenoh_table_ros2_keys():
    default = service_config_from_dict({}, {})
    assert default.ros2 == Ros2Config(enabled=True, prefix="", frame_id="map")
    cfg = service_config_from_dict({}, {"ros2": False, "ros2_prefix": "bot1", "ros2_frame_id": "odom"})
    assert cfg.ros2 == Ros2Config(enabled=False, prefix="bot1", frame_id="odom")
    for bad in ({"ros2": "yes"}, {"ros2_prefix": "/bot1"}, {"ros2_prefix": "a/*"}, {"ros2_frame_id": ""}):
        with pytest.raises((ServiceConfigError, Ros2ConfigError)) as exc:
            service_config_from_dict({}, bad, file="gw.toml")
        assert exc.value.table == "zenoh" and exc.value.key == next(iter(bad))
    with pytest.raises(ServiceConfigError):
        service_config_from_dict({}, {"ros2_namespace": "x"})


# ---- the gateway's data as messages ------------------------------------------------------------------
def test_odometry_from_the_kalman_covariance(typestore):
    x = np.array([4.0, 1.0, 0.2, 1.5, 0.05, 0.1, 0, 0, 0, 0])
    P = np.arange(64, dtype=float).reshape(8, 8) * 1e-3
    P = P + P.T
    m = odometry(x, P, 3.0, "map")
    d = _decode(typestore, encode_odometry(m), TYPE_ODOMETRY)
    C = np.asarray(d.pose.covariance).reshape(6, 6)
    T = np.asarray(d.twist.covariance).reshape(6, 6)
    for i, a in enumerate((0, 1, 5)):  # ROS x, y, rot z <- filter X, Y, psi / vx, vy, r
        for j, b in enumerate((0, 1, 5)):
            assert C[a, b] == P[i, j] and T[a, b] == P[3 + i, 3 + j]
    for k in (2, 3, 4):
        assert C[k, k] == UNKNOWN_VARIANCE and T[k, k] == UNKNOWN_VARIANCE
    assert (d.pose.pose.position.x, d.pose.pose.position.y) == (4.0, 1.0)
    assert (d.twist.twist.linear.x, d.twist.twist.linear.y, d.twist.twist.angular.z) == (1.5, 0.05, 0.1)


def test_odometry_defaults_without_covariance_and_none_without_estimate():
    x = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0, 0, 0, 0])
    m = odometry(x, np.full((8, 8), np.nan), 0.0, "map")
    C = np.asarray(m.pose_covariance).reshape(6, 6)
    assert C[0, 0] == RAW_POSE_STD[0] ** 2 and C[5, 5] == RAW_POSE_STD[2] ** 2 and C[0, 1] == 0.0
    assert planar_covariance(None, (0, 1, 2), (1.0, 2.0, 3.0))[7] == 4.0  # C[1, 1]
    assert odometry(np.full(10, np.nan), None, 0.0, "map") is None


def test_obstacle_markers_sit_on_the_path():
    sc = load_scenario("test4")
    ev = ObstacleEvent("box1", 5.0, 12.0, 0.5, 1.6, 0.4, 0.3, "box", vel_s_mps=1.0)
    (m,) = obstacle_markers([AcceptedObstacle(ev, 6.0)], sc.path, "map", 1.0)
    X, Y, psi = sc.path.pose_at(13.0 + 0.15)  # predicted 1 s ahead at 1 m/s, centre of its length
    assert math.isclose(m.x_m, X - math.sin(psi) * 0.5) and math.isclose(m.y_m, Y + math.cos(psi) * 0.5)
    assert m.z_m == 0.2 and m.yaw_rad == psi and m.scale_m == (0.3, 1.6, 0.4)
    assert (m.type, m.stamp_s, m.lifetime_s, m.id) == (MARKER_CUBE, 6.0, 1.0, marker_id("box1"))
    assert 0 <= marker_id("x") < 2**31 and marker_id("box1") == marker_id("box1") != marker_id("box2")


def test_diagnostic_status_of_the_status_message():
    st = {"schema_version": 1, "mode": "safe_stop", "stop_reasons": ["stale:ins"], "s_m": None, "x": 1.5}
    d = diagnostic_status(st)
    assert d.level == DIAG_ERROR and d.message == "safe_stop: stale:ins"
    assert dict(d.values) == {
        "schema_version": "1",
        "mode": "safe_stop",
        "stop_reasons": '["stale:ins"]',
        "s_m": "null",
        "x": "1.5",
    }
    assert diagnostic_status({"mode": "running"}).level == DIAG_OK
    assert diagnostic_status({"mode": "starting", "v": math.nan}).level == DIAG_WARN
