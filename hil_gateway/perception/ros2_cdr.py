"""ROS 2 messages as CDR bytes, written by hand: what a ROS 2 node receives through zenoh-bridge-ros2dds.

The bridge forwards a zenoh payload to DDS unchanged, so the payload is the serialized DDS sample:
the 4-byte encapsulation header ``00 01 00 00`` (CDR_LE: plain little-endian CDR, XCDR1) and the
message. Rules of plain CDR as ROS 2's DDS type support writes them (OMG DDS-XTypes 1.3, 7.4.3.5):

- a primitive of size n (1, 2, 4, 8 bytes) starts at a multiple of n counted from the first byte
  after the encapsulation header (padding with zeros before it);
- ``string``: uint32 length including the terminating NUL, the UTF-8 bytes, the NUL;
- ``T[]`` (unbounded sequence): uint32 element count, then the elements; ``T[N]``: N elements, no count;
- a nested message: its fields in order (no header, no alignment of its own).

Message layouts (``ros2 interface show``; the same from Humble to Jazzy; Foxy's Marker is shorter and
not supported): builtin_interfaces/Time, std_msgs/Header, nav_msgs/Odometry,
diagnostic_msgs/DiagnosticArray, visualization_msgs/MarkerArray (docs/service.md, "ROS 2 topics").
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"

# DDS type names (zenoh-bridge-ros2dds and rmw_* use these; "ros2 topic echo TOPIC TYPE" takes the first)
TYPE_ODOMETRY = "nav_msgs/msg/Odometry"
TYPE_DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
TYPE_MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"

# diagnostic_msgs/DiagnosticStatus levels
DIAG_OK, DIAG_WARN, DIAG_ERROR, DIAG_STALE = 0, 1, 2, 3
# visualization_msgs/Marker types and actions used here
MARKER_CUBE = 1
MARKER_ADD, MARKER_DELETE, MARKER_DELETEALL = 0, 2, 3


class CdrWriter:
    """Little-endian plain CDR into a byte buffer (``bytes()`` includes the encapsulation header)."""

    def __init__(self) -> None:
        self._buf = bytearray()  # the payload after the encapsulation header (alignment origin)

    def _align(self, n: int) -> None:
        pad = -len(self._buf) % n
        if pad:
            self._buf.extend(b"\x00" * pad)

    def _put(self, fmt: str, size: int, value: object) -> None:
        self._align(size)
        self._buf.extend(struct.pack("<" + fmt, value))

    def uint8(self, v: int) -> None:
        self._put("B", 1, v)

    def boolean(self, v: bool) -> None:
        self._put("B", 1, 1 if v else 0)

    def int32(self, v: int) -> None:
        self._put("i", 4, v)

    def uint32(self, v: int) -> None:
        self._put("I", 4, v)

    def float32(self, v: float) -> None:
        self._put("f", 4, v)

    def float64(self, v: float) -> None:
        self._put("d", 8, v)

    def float64_array(self, values: Sequence[float], n: int) -> None:
        """A fixed-size ``float64[n]`` (no count)."""
        if len(values) != n:
            raise ValueError(f"float64[{n}] needs {n} values, got {len(values)}")
        self._align(8)
        self._buf.extend(struct.pack(f"<{n}d", *values))

    def string(self, s: str) -> None:
        data = s.encode("utf-8")
        if b"\x00" in data:
            raise ValueError("a CDR string cannot hold NUL")
        self.uint32(len(data) + 1)
        self._buf.extend(data)
        self._buf.append(0)

    def sequence_length(self, n: int) -> None:
        """The count before the elements of an unbounded sequence."""
        self.uint32(n)

    def octets(self, data: bytes) -> None:
        """``uint8[]``: count and bytes."""
        self.uint32(len(data))
        self._buf.extend(data)

    def __bytes__(self) -> bytes:
        return ENCAPSULATION_CDR_LE + bytes(self._buf)


# ---- the pieces ------------------------------------------------------------------------------------------
def time_msg(t_s: float) -> tuple[int, int]:
    """builtin_interfaces/Time (sec int32, nanosec uint32) of a clock value in s (non-finite or < 0: 0)."""
    if not math.isfinite(t_s) or t_s <= 0.0:
        return 0, 0
    ns = round(t_s * 1e9)
    return ns // 1_000_000_000, ns % 1_000_000_000


def _time(w: CdrWriter, t_s: float) -> None:
    sec, nsec = time_msg(t_s)
    w.int32(sec)
    w.uint32(nsec)


def _duration(w: CdrWriter, d_s: float) -> None:
    """builtin_interfaces/Duration (sec int32, nanosec uint32), d_s >= 0."""
    _time(w, d_s)


def _header(w: CdrWriter, stamp_s: float, frame_id: str) -> None:
    """std_msgs/Header: stamp, frame_id."""
    _time(w, stamp_s)
    w.string(frame_id)


def yaw_quaternion(yaw_rad: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by yaw about z (REP 103: z up, yaw counter-clockwise from x)."""
    return 0.0, 0.0, math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad)


def _pose(w: CdrWriter, x: float, y: float, z: float, yaw_rad: float) -> None:
    """geometry_msgs/Pose: Point (x, y, z float64), Quaternion (x, y, z, w float64)."""
    for v in (x, y, z, *yaw_quaternion(yaw_rad)):
        w.float64(v)


# ---- nav_msgs/Odometry -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Odometry:
    """A planar nav_msgs/Odometry (SI units; REP 105 frames).

    Attributes:
        stamp_s: header stamp, s. frame_id: the pose's frame ("map"). child_frame_id: the twist's frame
        ("base_link"). x_m, y_m, yaw_rad: pose in frame_id. vx_mps, vy_mps, yaw_rate_radps: body-frame
        velocities (in child_frame_id). pose_covariance, twist_covariance: 6x6 row-major (x, y, z, rot x,
        rot y, rot z), 36 values each.
    """

    stamp_s: float
    frame_id: str
    child_frame_id: str
    x_m: float
    y_m: float
    yaw_rad: float
    vx_mps: float
    vy_mps: float
    yaw_rate_radps: float
    pose_covariance: tuple[float, ...] = (0.0,) * 36
    twist_covariance: tuple[float, ...] = (0.0,) * 36


def encode_odometry(m: Odometry) -> bytes:
    """nav_msgs/Odometry: header, child_frame_id, PoseWithCovariance (pose, float64[36]),
    TwistWithCovariance (twist: linear, angular Vector3; float64[36])."""
    w = CdrWriter()
    _header(w, m.stamp_s, m.frame_id)
    w.string(m.child_frame_id)
    _pose(w, m.x_m, m.y_m, 0.0, m.yaw_rad)
    w.float64_array(m.pose_covariance, 36)
    for v in (m.vx_mps, m.vy_mps, 0.0, 0.0, 0.0, m.yaw_rate_radps):
        w.float64(v)
    w.float64_array(m.twist_covariance, 36)
    return bytes(w)


# ---- diagnostic_msgs/DiagnosticArray ---------------------------------------------------------------------
@dataclass(frozen=True)
class DiagnosticStatus:
    """diagnostic_msgs/DiagnosticStatus: level (DIAG_*), name, message, hardware_id, key/value pairs."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: tuple[tuple[str, str], ...] = ()


def encode_diagnostic_array(stamp_s: float, frame_id: str, statuses: Sequence[DiagnosticStatus]) -> bytes:
    """diagnostic_msgs/DiagnosticArray: header, DiagnosticStatus[] (level byte, name, message,
    hardware_id, KeyValue[] (key, value))."""
    w = CdrWriter()
    _header(w, stamp_s, frame_id)
    w.sequence_length(len(statuses))
    for st in statuses:
        w.uint8(st.level)
        w.string(st.name)
        w.string(st.message)
        w.string(st.hardware_id)
        w.sequence_length(len(st.values))
        for key, value in st.values:
            w.string(key)
            w.string(value)
    return bytes(w)


# ---- visualization_msgs/MarkerArray ----------------------------------------------------------------------
@dataclass(frozen=True)
class Marker:
    """A visualization_msgs/Marker of one shape (no points, colours, texture or mesh).

    Attributes:
        stamp_s, frame_id: header. ns, id: the marker's identity (a new marker with the same ns and id
        replaces the old one). type: MARKER_CUBE, ... action: MARKER_ADD / MARKER_DELETE / MARKER_DELETEALL.
        x_m, y_m, z_m, yaw_rad: pose of the shape's centre. scale_m: (x, y, z) size, m.
        rgba: colour, 0..1. lifetime_s: how long a viewer shows it, s (0: until replaced). text: the
        marker's text (shown only by TEXT_VIEW_FACING; kept as a label otherwise).
    """

    stamp_s: float
    frame_id: str
    ns: str
    id: int
    type: int = MARKER_CUBE
    action: int = MARKER_ADD
    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    yaw_rad: float = 0.0
    scale_m: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    lifetime_s: float = 0.0
    frame_locked: bool = False
    text: str = ""


def _marker(w: CdrWriter, m: Marker) -> None:
    """visualization_msgs/Marker (Humble .. Jazzy layout)."""
    _header(w, m.stamp_s, m.frame_id)
    w.string(m.ns)
    w.int32(m.id)
    w.int32(m.type)
    w.int32(m.action)
    _pose(w, m.x_m, m.y_m, m.z_m, m.yaw_rad)
    for v in m.scale_m:  # geometry_msgs/Vector3
        w.float64(v)
    for v in m.rgba:  # std_msgs/ColorRGBA (float32 r, g, b, a)
        w.float32(v)
    _duration(w, m.lifetime_s)
    w.boolean(m.frame_locked)
    w.sequence_length(0)  # points: geometry_msgs/Point[]
    w.sequence_length(0)  # colors: std_msgs/ColorRGBA[]
    w.string("")  # texture_resource
    _header(w, 0.0, "")  # texture: sensor_msgs/CompressedImage (header, format, uint8[] data)
    w.string("")
    w.octets(b"")
    w.sequence_length(0)  # uv_coordinates: UVCoordinate[]
    w.string(m.text)
    w.string("")  # mesh_resource
    w.string("")  # mesh_file: visualization_msgs/MeshFile (filename, uint8[] data)
    w.octets(b"")
    w.boolean(False)  # mesh_use_embedded_materials


def encode_marker_array(markers: Sequence[Marker]) -> bytes:
    """visualization_msgs/MarkerArray: Marker[]."""
    w = CdrWriter()
    w.sequence_length(len(markers))
    for m in markers:
        _marker(w, m)
    return bytes(w)
