"""The gateway's ROS 2 view: odometry, obstacle markers and diagnostics as CDR on zenoh (docs/service.md).

Published through ``GatewayZenoh.publish_ros2`` on the keys zenoh-bridge-ros2dds maps to ROS 2 topics
(perception.ros2_topics), when ``[zenoh] ros2`` is on:

- ``/bitnaza/odom`` nav_msgs/Odometry, every cycle with an estimate: the pose (X, Y, psi of x, paper
  section 2.1) in ``ros2_frame_id`` ("map": the scenario's local ENU frame), the body velocities (vx, vy,
  r) in ``base_link``; covariances from the Kalman filter's P, otherwise ``RAW_*_STD`` (below).
- ``/bitnaza/obstacles`` visualization_msgs/MarkerArray, in each cycle that accepted obstacle events:
  one CUBE per accepted event (RViz and Foxglove draw it as it is; vision_msgs is not part of a stock
  ROS 2 install). ns "obstacles", id from the track id, lifetime the perception hold time.
- ``/diagnostics`` diagnostic_msgs/DiagnosticArray, every status period: the status message as one
  DiagnosticStatus (level from the mode, each status field a key/value), which rqt_robot_monitor,
  the diagnostic aggregator and Foxglove's diagnostics panels read without knowing our JSON schema.

Stamps are the perception clock (lockstep: the cycle clock; realtime: Unix time, as ROS time).
"""

from __future__ import annotations

import json
import math
import zlib
from collections.abc import Sequence
from struct import error as struct_error
from typing import Any

import numpy as np

from hil_gateway.perception.ros2_cdr import (
    DIAG_ERROR,
    DIAG_OK,
    DIAG_WARN,
    MARKER_CUBE,
    DiagnosticStatus,
    Marker,
    Odometry,
    encode_diagnostic_array,
    encode_marker_array,
    encode_odometry,
)
from hil_gateway.perception.ros2_topics import (
    BODY_FRAME,
    TOPIC_DIAGNOSTICS,
    TOPIC_OBSTACLES,
    TOPIC_ODOMETRY,
    Ros2Config,
)
from hil_gateway.service.record import AcceptedObstacle, CycleRecord

#: variance of the axes a planar estimate does not have (z, roll, pitch and their rates): "unknown"
UNKNOWN_VARIANCE = 1e6
#: 1-sigma of (X m, Y m, psi rad) and (vx m/s, vy m/s, r rad/s) assumed when the estimator has no
#: covariance (``[service] estimator = "raw"``): RTK INS position, 1 deg yaw; 0.05 m/s, 1 deg/s
RAW_POSE_STD = (0.05, 0.05, math.radians(1.0))
RAW_TWIST_STD = (0.05, 0.05, math.radians(1.0))
HARDWARE_ID = "bitnaza"
DIAGNOSTIC_NAME = "hil_gateway: gateway"
OBSTACLE_NS = "obstacles"
OBSTACLE_RGBA = (1.0, 0.35, 0.1, 0.8)

_POSE_STATES = (0, 1, 2)  # X, Y, psi in the filter state (estimation.kalman.STATE_NAMES)
_TWIST_STATES = (3, 4, 5)  # vx, vy, r
_PLANAR_AXES = (0, 1, 5)  # x, y, rot z in a ROS 6x6 covariance


def planar_covariance(
    P: np.ndarray | None, states: Sequence[int], raw_std: Sequence[float]
) -> tuple[float, ...]:
    """A ROS 6x6 row-major covariance (x, y, z, rot x, rot y, rot z) from the filter covariance ``P``
    over ``states`` (three indices for x, y, rot z); non-finite or missing P: ``raw_std`` squared on the
    diagonal. The other axes get ``UNKNOWN_VARIANCE``."""
    C = np.zeros((6, 6))
    C[np.diag_indices(6)] = UNKNOWN_VARIANCE
    idx = list(states)
    sub = None
    if P is not None:
        P = np.asarray(P, dtype=float)
        if P.ndim == 2 and P.shape[0] > max(idx) and P.shape[1] > max(idx):
            sub = P[np.ix_(idx, idx)]
            if not np.all(np.isfinite(sub)):
                sub = None
    if sub is None:
        sub = np.diag(np.square(np.asarray(raw_std, dtype=float)))
    C[np.ix_(_PLANAR_AXES, _PLANAR_AXES)] = sub
    return tuple(float(v) for v in C.ravel())


def odometry(x: np.ndarray, P: np.ndarray | None, stamp_s: float, frame_id: str) -> Odometry | None:
    """nav_msgs/Odometry of the estimate x (10,) (None when its pose or velocities are not finite)."""
    v = np.asarray(x, dtype=float)[:6]
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        return None
    return Odometry(
        stamp_s=stamp_s,
        frame_id=frame_id,
        child_frame_id=BODY_FRAME,
        x_m=float(v[0]),
        y_m=float(v[1]),
        yaw_rad=float(v[2]),
        vx_mps=float(v[3]),
        vy_mps=float(v[4]),
        yaw_rate_radps=float(v[5]),
        pose_covariance=planar_covariance(P, _POSE_STATES, RAW_POSE_STD),
        twist_covariance=planar_covariance(P, _TWIST_STATES, RAW_TWIST_STD),
    )


def marker_id(track_id: str) -> int:
    """A stable int32 marker id for a perception track id (CRC-32, 31 bits)."""
    return zlib.crc32(str(track_id).encode("utf-8")) & 0x7FFFFFFF


def obstacle_markers(
    accepted: Sequence[AcceptedObstacle], path: Any, frame_id: str, lifetime_s: float
) -> list[Marker]:
    """One CUBE per accepted event, in the fixed frame: the event's box (length along the path, width
    across, height) predicted to the perception clock it was accepted at, centred ``lateral_m`` left of
    the path at its near edge + half its length, turned with the path's heading there."""
    out = []
    for a in accepted:
        ob = a.event
        s_near, lateral = ob.predicted(a.clock_s)
        X, Y, psi = path.pose_at(s_near + 0.5 * ob.length_m)
        out.append(
            Marker(
                stamp_s=a.clock_s,
                frame_id=frame_id,
                ns=OBSTACLE_NS,
                id=marker_id(ob.id),
                type=MARKER_CUBE,
                x_m=X - math.sin(psi) * lateral,
                y_m=Y + math.cos(psi) * lateral,
                z_m=0.5 * ob.height_m,
                yaw_rad=psi,
                scale_m=(ob.length_m, ob.width_m, ob.height_m),
                rgba=OBSTACLE_RGBA,
                lifetime_s=lifetime_s,
                text=f"{ob.kind} {ob.id}",
            )
        )
    return out


def _text(value: object) -> str:
    if isinstance(value, str):
        return value
    try:
        return json.dumps(value, separators=(",", ":"), allow_nan=False, default=str)
    except ValueError:  # nan / inf
        return str(value)


def diagnostic_status(status: dict[str, Any]) -> DiagnosticStatus:
    """The status message (service.status, schema v1) as one DiagnosticStatus: level OK while running,
    WARN while starting or shutting down, ERROR in a safe stop; message the mode and the stop reasons;
    every field a key/value (text as it is, the rest as compact JSON)."""
    mode = str(status.get("mode", ""))
    level = {"running": DIAG_OK, "safe_stop": DIAG_ERROR}.get(mode, DIAG_WARN)
    reasons = status.get("stop_reasons") or []
    message = mode + (": " + ", ".join(str(r) for r in reasons) if reasons and mode == "safe_stop" else "")
    values = tuple((str(k), _text(v)) for k, v in status.items())
    return DiagnosticStatus(level, DIAGNOSTIC_NAME, message, HARDWARE_ID, values)


class Ros2Publisher:
    """Sends the gateway's ROS 2 messages through a zenoh link with ``publish_ros2(topic, payload)``: a
    gateway hook (``runner.open_service`` adds it when the link declared the ROS 2 publishers).

    Args:
        link: GatewayZenoh (or anything with ``publish_ros2``).
        cfg: the ``[zenoh] ros2*`` settings (frame id).
        path: the scenario's reference path (obstacle positions are along it).
        hold_s: marker lifetime: how long the gateway keeps an obstacle without a new event, s.
    """

    def __init__(self, link: Any, cfg: Ros2Config, path: Any, hold_s: float) -> None:
        self.link, self.cfg, self.path, self.hold_s = link, cfg, path, float(hold_s)
        self.errors = 0  # messages that could not be built (counted, skipped)

    def __call__(self, rec: CycleRecord) -> None:
        """One cycle's messages, stamped with its perception clock: the diagnostics of the status it
        published (if any), then odometry and obstacle markers. Never raises."""
        if rec.status is not None:
            self.on_status(rec.status, rec.perception_clock_s)
        self.on_record(rec, rec.covariance, rec.perception_clock_s)

    def on_record(self, rec: CycleRecord, covariance: np.ndarray | None, stamp_s: float) -> None:
        """Odometry of the cycle's estimate; markers of the events it accepted. Never raises."""
        try:
            odom = odometry(rec.x, covariance, stamp_s, self.cfg.frame_id)
            if odom is not None:
                self.link.publish_ros2(TOPIC_ODOMETRY, encode_odometry(odom))
            if rec.accepted_obstacles:
                markers = obstacle_markers(rec.accepted_obstacles, self.path, self.cfg.frame_id, self.hold_s)
                self.link.publish_ros2(TOPIC_OBSTACLES, encode_marker_array(markers))
        except (ValueError, TypeError, OverflowError, struct_error):
            self.errors += 1

    def on_status(self, status: dict[str, Any], stamp_s: float) -> None:
        """The status as a DiagnosticArray. Never raises."""
        try:
            payload = encode_diagnostic_array(stamp_s, "", [diagnostic_status(status)])
            self.link.publish_ros2(TOPIC_DIAGNOSTICS, payload)
        except (ValueError, TypeError, OverflowError, struct_error):
            self.errors += 1
