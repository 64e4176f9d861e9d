"""MCAP telemetry of a run for Foxglove: JSON messages with JSON-schema channels (the ``mcap`` package).

Topics (log time = the cycle clock ``t_s``; every message also carries ``mission_t_s`` where it helps):

| topic | schema | content |
|---|---|---|
| ``/pose/fix`` | ``foxglove.LocationFix`` | the estimate's X, Y via the scenario's WGS-84 origin (Map) |
| ``/tf`` | ``foxglove.FrameTransform`` | ``world`` -> ``base_link`` from the estimated X, Y, yaw (3D) |
| ``/pose/estimate`` | ``hil_gateway.StateEstimate`` | the (10,) state estimate by name |
| ``/obstacles`` | ``foxglove.SceneUpdate`` | every accepted obstacle event as a cube, in ``world`` |
| ``/world/path`` | ``foxglove.SceneUpdate`` | the reference path as a line, once |
| ``/world/obstacles`` | ``foxglove.SceneUpdate`` | the scenario's obstacles (ground truth), once |
| ``/wheels/torque`` | ``hil_gateway.WheelTorques`` | torque per wheel W1..W4, N m |
| ``/legs/cylinders`` | ``hil_gateway.Cylinders`` | per leg: 6 cylinder set-points and positions, m |
| ``/legs/pose`` | ``hil_gateway.LegPose`` | track width and body raise: planned and measured, m |
| ``/control/tracking_error`` | ``hil_gateway.TrackingError`` | e = x - x* (X m, Y m, yaw rad) |
| ``/control/event`` | ``hil_gateway.ControlEvent`` | Gamma (eq 9), behaviour, mode, solver ok |
| ``/control/solve_time`` | ``hil_gateway.SolveTime`` | MPC solve time, s and ms |
| ``/bus/health`` | ``hil_gateway.BusHealth`` | frames read, bad frames by reason, deadline misses, lateness |

Values that are not known (nan) are written as JSON ``null``; a pose is written only once it is finite.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import Writer

from hil_gateway import __version__
from hil_gateway.service.record import CycleRecord
from hil_gateway.world.geodesy import EnuOrigin, enu_to_geodetic
from hil_gateway.world.obstacles import ObstacleEvent
from hil_gateway.world.scenario import Scenario

WORLD_FRAME = "world"
BODY_FRAME = "base_link"
PATH_STEP_M = 0.25  # spacing of the drawn reference path's points, m

# ---- JSON schemas (the fields Foxglove reads; names and types as the foxglove schemas) --------------
_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_TIME = {"type": "object", "properties": {"sec": _INT, "nsec": _INT}, "required": ["sec", "nsec"]}
_VEC3 = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}, "required": ["x", "y", "z"]}
_QUAT = {
    "type": "object",
    "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM},
    "required": ["x", "y", "z", "w"],
}
_COLOR = {
    "type": "object",
    "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM},
    "required": ["r", "g", "b", "a"],
}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_KV = {"type": "object", "properties": {"key": _STR, "value": _STR}, "required": ["key", "value"]}


def _obj(title: str, props: dict[str, Any], required: list[str] | None = None) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props, "required": required or list(props)}


def _array(item: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": item}


SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.LocationFix": _obj(
        "foxglove.LocationFix",
        {
            "timestamp": _TIME,
            "frame_id": _STR,
            "latitude": _NUM,
            "longitude": _NUM,
            "altitude": _NUM,
            "position_covariance": {**_array(_NUM), "minItems": 9, "maxItems": 9},
            "position_covariance_type": _INT,
            "heading": _NUM,
        },
        ["timestamp", "frame_id", "latitude", "longitude", "altitude", "position_covariance"],
    ),
    "foxglove.FrameTransform": _obj(
        "foxglove.FrameTransform",
        {
            "timestamp": _TIME,
            "parent_frame_id": _STR,
            "child_frame_id": _STR,
            "translation": _VEC3,
            "rotation": _QUAT,
        },
    ),
    "foxglove.SceneUpdate": _obj(
        "foxglove.SceneUpdate",
        {
            "deletions": _array(
                {"type": "object", "properties": {"timestamp": _TIME, "type": _INT, "id": _STR}}
            ),
            "entities": _array(
                {
                    "type": "object",
                    "properties": {
                        "timestamp": _TIME,
                        "frame_id": _STR,
                        "id": _STR,
                        "lifetime": _TIME,
                        "frame_locked": _BOOL,
                        "metadata": _array(_KV),
                        "cubes": _array(
                            {"type": "object", "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR}}
                        ),
                        "lines": _array(
                            {
                                "type": "object",
                                "properties": {
                                    "type": _INT,
                                    "pose": _POSE,
                                    "thickness": _NUM,
                                    "scale_invariant": _BOOL,
                                    "points": _array(_VEC3),
                                    "color": _COLOR,
                                    "colors": _array(_COLOR),
                                    "indices": _array(_INT),
                                },
                            }
                        ),
                    },
                }
            ),
        },
    ),
    "hil_gateway.StateEstimate": _obj(
        "hil_gateway.StateEstimate",
        {
            "timestamp": _TIME,
            "mission_t_s": _NUM,
            "x_m": _NUM_OR_NULL,
            "y_m": _NUM_OR_NULL,
            "yaw_rad": _NUM_OR_NULL,
            "vx_mps": _NUM_OR_NULL,
            "vy_mps": _NUM_OR_NULL,
            "yaw_rate_radps": _NUM_OR_NULL,
            "wheel_speed_radps": _array(_NUM_OR_NULL),
        },
    ),
    "hil_gateway.WheelTorques": _obj(
        "hil_gateway.WheelTorques",
        {"timestamp": _TIME, "mission_t_s": _NUM, **{f"w{w}_nm": _NUM for w in range(1, 5)}},
    ),
    "hil_gateway.Cylinders": _obj(
        "hil_gateway.Cylinders",
        {
            "timestamp": _TIME,
            "mission_t_s": _NUM,
            **{
                f"leg{g}": _obj(
                    f"leg{g}", {"target_m": _array(_NUM_OR_NULL), "position_m": _array(_NUM_OR_NULL)}
                )
                for g in range(1, 5)
            },
        },
    ),
    "hil_gateway.LegPose": _obj(
        "hil_gateway.LegPose",
        {
            "timestamp": _TIME,
            "mission_t_s": _NUM,
            "track_set_m": _NUM_OR_NULL,
            "track_m": _NUM_OR_NULL,
            "body_raise_set_m": _NUM_OR_NULL,
            "body_raise_m": _NUM_OR_NULL,
        },
    ),
    "hil_gateway.TrackingError": _obj(
        "hil_gateway.TrackingError",
        {
            "timestamp": _TIME,
            "mission_t_s": _NUM,
            "x_m": _NUM_OR_NULL,
            "y_m": _NUM_OR_NULL,
            "yaw_rad": _NUM_OR_NULL,
        },
    ),
    "hil_gateway.ControlEvent": _obj(
        "hil_gateway.ControlEvent",
        {
            "timestamp": _TIME,
            "mission_t_s": _NUM,
            "gamma": _INT,
            "behaviour": _STR,
            "mode": _STR,
            "solver_ok": _BOOL,
        },
    ),
    "hil_gateway.SolveTime": _obj(
        "hil_gateway.SolveTime",
        {"timestamp": _TIME, "mission_t_s": _NUM, "solve_s": _NUM_OR_NULL, "solve_ms": _NUM_OR_NULL},
    ),
    "hil_gateway.BusHealth": _obj(
        "hil_gateway.BusHealth",
        {
            "timestamp": _TIME,
            "mission_t_s": _NUM,
            "frames": _INT,
            "frame_errors_total": _INT,
            "frame_errors": {"type": "object", "additionalProperties": _INT},
            "deadline_misses": _INT,
            "late_s": _NUM,
            "feedback_to_command_s": _NUM_OR_NULL,
        },
    ),
}

TOPICS: dict[str, str] = {
    "/pose/fix": "foxglove.LocationFix",
    "/tf": "foxglove.FrameTransform",
    "/pose/estimate": "hil_gateway.StateEstimate",
    "/obstacles": "foxglove.SceneUpdate",
    "/world/path": "foxglove.SceneUpdate",
    "/world/obstacles": "foxglove.SceneUpdate",
    "/wheels/torque": "hil_gateway.WheelTorques",
    "/legs/cylinders": "hil_gateway.Cylinders",
    "/legs/pose": "hil_gateway.LegPose",
    "/control/tracking_error": "hil_gateway.TrackingError",
    "/control/event": "hil_gateway.ControlEvent",
    "/control/solve_time": "hil_gateway.SolveTime",
    "/bus/health": "hil_gateway.BusHealth",
}


# ---- message helpers ---------------------------------------------------------------------------------
def stamp(t_s: float) -> dict[str, int]:
    """foxglove time {sec, nsec} of a clock value in s (>= 0)."""
    ns = max(0, round(t_s * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _num(v: float) -> float | None:
    """A JSON number, or null for nan / inf."""
    v = float(v)
    return v if math.isfinite(v) else None


def _yaw_quat(yaw_rad: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw_rad), "w": math.cos(0.5 * yaw_rad)}


def obstacle_cube(
    scenario: Scenario, ob: ObstacleEvent | Any, t_s: float, color: dict[str, float], s_m: float | None = None
) -> dict[str, Any]:
    """A SceneEntity with one cube for an obstacle in path coordinates (near edge ``s_m`` along the path,
    centre ``lateral_m`` left of it), placed in the world frame along the path's heading."""
    s_near = ob.s_m if s_m is None else s_m
    X, Y, psi = scenario.path.pose_at(s_near + 0.5 * ob.length_m)
    cx, cy = X - math.sin(psi) * ob.lateral_m, Y + math.cos(psi) * ob.lateral_m
    return {
        "timestamp": stamp(t_s),
        "frame_id": WORLD_FRAME,
        "id": str(ob.id),
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": "kind", "value": str(ob.kind)}],
        "cubes": [
            {
                "pose": {
                    "position": {"x": cx, "y": cy, "z": 0.5 * ob.height_m},
                    "orientation": _yaw_quat(psi),
                },
                "size": {"x": ob.length_m, "y": ob.width_m, "z": ob.height_m},
                "color": color,
            }
        ],
        "lines": [],
    }


PERCEIVED = {"r": 1.0, "g": 0.35, "b": 0.1, "a": 0.8}
GROUND_TRUTH = {"r": 0.6, "g": 0.6, "b": 0.6, "a": 0.4}
PATH_COLOR = {"r": 0.2, "g": 0.6, "b": 1.0, "a": 1.0}


CHUNK_BYTES = 64 << 10
"""MCAP chunk size, bytes (the library's default is 1 MiB). A chunk is compressed (zstd) and indexed in one
go, holding the GIL: measured on a Test 4 run's records, 1 MiB chunks made one record in ~500 take 9.8 ms
to write (a 20 ms control thread of the same process waits that long for the GIL, three times as long in
User-Mode Linux), 64 KiB chunks at most 1.3 ms, for a file 5 % larger."""


class _McapFile:
    """An MCAP file being written: opened and started here, finished by ``close()`` (idempotent)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._file = self.path.open("wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES)
        self._writer.start(profile="", library=f"hil-gateway {__version__}")
        self._closed = False

    def close(self) -> None:
        """Finish the file (summary, index). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._file.close()


class McapTelemetryWriter(_McapFile):
    """Writes the run's MCAP: ``add(record)`` per cycle, ``close()`` at the end (summary and index).

    Args:
        path: the .mcap file.
        scenario: WGS-84 origin (LocationFix) and path (obstacles, the drawn path).
    """

    def __init__(self, path: Path, scenario: Scenario) -> None:
        super().__init__(path)
        self.scenario = scenario
        self.origin = EnuOrigin(*scenario.origin)
        schema_ids = {
            name: self._writer.register_schema(name=name, encoding="jsonschema", data=json.dumps(s).encode())
            for name, s in SCHEMAS.items()
        }
        self._channels = {
            topic: self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_ids[name]
            )
            for topic, name in TOPICS.items()
        }
        self.messages: dict[str, int] = dict.fromkeys(TOPICS, 0)
        self._started = False

    def _put(self, topic: str, t_s: float, msg: dict[str, Any]) -> None:
        ns = max(0, round(t_s * 1e9))
        data = json.dumps(msg, allow_nan=False, separators=(",", ":")).encode()
        self._writer.add_message(self._channels[topic], log_time=ns, data=data, publish_time=ns)
        self.messages[topic] += 1

    def _world(self, t_s: float) -> None:
        """The reference path and the scenario's obstacles, once at the start."""
        path = self.scenario.path
        s = np.arange(0.0, path.length_m + PATH_STEP_M, PATH_STEP_M)
        poses = path.poses_at(np.minimum(s, path.length_m))
        line = {
            "type": 0,  # LINE_STRIP
            "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _yaw_quat(0.0)},
            "thickness": 0.05,
            "scale_invariant": False,
            "points": [{"x": float(p[0]), "y": float(p[1]), "z": 0.0} for p in poses],
            "color": PATH_COLOR,
            "colors": [],
            "indices": [],
        }
        entity = {
            "timestamp": stamp(t_s),
            "frame_id": WORLD_FRAME,
            "id": "reference_path",
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False,
            "metadata": [{"key": "scenario", "value": self.scenario.name}],
            "cubes": [],
            "lines": [line],
        }
        self._put("/world/path", t_s, {"deletions": [], "entities": [entity]})
        cubes = [obstacle_cube(self.scenario, ob, t_s, GROUND_TRUTH) for ob in self.scenario.obstacles]
        self._put("/world/obstacles", t_s, {"deletions": [], "entities": cubes})

    def add(self, rec: CycleRecord) -> None:
        """The messages of one cycle."""
        t, tm = rec.t_s, {"timestamp": stamp(rec.t_s), "mission_t_s": rec.mission_t_s}
        if not self._started:
            self._started = True
            self._world(t)
        x = np.asarray(rec.x, dtype=float)
        if np.all(np.isfinite(x[:3])):
            lat, lon, alt = enu_to_geodetic(x[0], x[1], 0.0, self.origin)
            self._put(
                "/pose/fix",
                t,
                {
                    "timestamp": tm["timestamp"],
                    "frame_id": BODY_FRAME,
                    "latitude": float(lat),
                    "longitude": float(lon),
                    "altitude": float(alt),
                    "position_covariance": [0.0] * 9,
                    "position_covariance_type": 0,  # UNKNOWN
                    "heading": (math.pi / 2 - float(x[2])) % (2 * math.pi),  # clockwise from north
                },
            )
            self._put(
                "/tf",
                t,
                {
                    "timestamp": tm["timestamp"],
                    "parent_frame_id": WORLD_FRAME,
                    "child_frame_id": BODY_FRAME,
                    "translation": {"x": float(x[0]), "y": float(x[1]), "z": 0.0},
                    "rotation": _yaw_quat(float(x[2])),
                },
            )
        self._put(
            "/pose/estimate",
            t,
            {
                **tm,
                "x_m": _num(x[0]),
                "y_m": _num(x[1]),
                "yaw_rad": _num(x[2]),
                "vx_mps": _num(x[3]),
                "vy_mps": _num(x[4]),
                "yaw_rate_radps": _num(x[5]),
                "wheel_speed_radps": [_num(v) for v in x[6:10]],
            },
        )
        if rec.accepted_obstacles:
            entities = [
                obstacle_cube(self.scenario, a.event, t, PERCEIVED, s_m=a.event.predicted(a.clock_s)[0])
                for a in rec.accepted_obstacles
            ]
            self._put("/obstacles", t, {"deletions": [], "entities": entities})
        self._put(
            "/wheels/torque", t, {**tm, **{f"w{w}_nm": float(rec.torque_nm[w - 1]) for w in range(1, 5)}}
        )
        cyl = {
            f"leg{g}": {
                "target_m": [_num(v) for v in rec.cylinder_target_m[g - 1]],
                "position_m": [_num(v) for v in rec.cylinder_position_m[g - 1]],
            }
            for g in range(1, 5)
        }
        self._put("/legs/cylinders", t, {**tm, **cyl})
        cmd = rec.command
        self._put(
            "/legs/pose",
            t,
            {
                **tm,
                "track_set_m": _num(cmd.track_m) if cmd is not None else None,
                "track_m": _num(rec.track_m),
                "body_raise_set_m": _num(cmd.body_raise_m) if cmd is not None else None,
                "body_raise_m": _num(rec.body_raise_m),
            },
        )
        e = np.asarray(rec.tracking_error, dtype=float)
        self._put(
            "/control/tracking_error", t, {**tm, "x_m": _num(e[0]), "y_m": _num(e[1]), "yaw_rad": _num(e[2])}
        )
        self._put(
            "/control/event",
            t,
            {
                **tm,
                "gamma": int(rec.gamma),
                "behaviour": rec.behaviour,
                "mode": rec.mode.value,
                "solver_ok": bool(rec.solver_ok),
            },
        )
        self._put(
            "/control/solve_time",
            t,
            {**tm, "solve_s": _num(rec.solve_s), "solve_ms": _num(rec.solve_s * 1e3)},
        )
        self._put(
            "/bus/health",
            t,
            {
                **tm,
                "frames": int(rec.frames),
                "frame_errors_total": int(sum(rec.frame_errors.values())),
                "frame_errors": dict(rec.frame_errors),
                "deadline_misses": int(rec.deadline_misses),
                "late_s": float(rec.late_s),
                "feedback_to_command_s": (
                    _num(rec.feedback_to_command_s) if rec.feedback_to_command_s is not None else None
                ),
            },
        )


def _json_type(value: object) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "number"
    return "string"


def _json_value(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, bool | int | float | str) or value is None:
        return value
    return str(value)


class McapSignalWriter(_McapFile):
    """``hil-gateway decode -o out.mcap``: each decoded message as JSON on ``/can/<bus>/<device>/<kind>``
    (log time = the frame's timestamp), its signals by name in SI units, a JSON schema per topic from
    the first message's signals (``hil_gateway.can.<kind>``)."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self._channels: dict[str, int] = {}
        self.messages = 0

    def _channel(self, topic: str, kind: str, signals: dict[str, object]) -> int:
        if topic not in self._channels:
            props: dict[str, Any] = {"timestamp": _TIME}
            props.update({k: {"type": [_json_type(v), "null"]} for k, v in signals.items()})
            schema = {"title": f"hil_gateway.can.{kind}", "type": "object", "properties": props}
            sid = self._writer.register_schema(
                name=f"hil_gateway.can.{kind}", encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        return self._channels[topic]

    def add(self, bus: str, decoded: Any) -> None:
        """One decoded message (hil_gateway.can.codec.Decoded)."""
        topic = f"/can/{bus}/{decoded.device}/{decoded.kind}"
        channel = self._channel(topic, decoded.kind, decoded.signals)
        msg = {"timestamp": stamp(decoded.timestamp_s)}
        msg.update({k: _json_value(v) for k, v in decoded.signals.items()})
        ns = max(0, round(decoded.timestamp_s * 1e9))
        data = json.dumps(msg, allow_nan=False, separators=(",", ":")).encode()
        self._writer.add_message(channel, log_time=ns, data=data, publish_time=ns)
        self.messages += 1
