"""Scenarios: the world (path, obstacles, grade, surface) and the reference x*(t) of one run.

A scenario is a TOML file (schema: docs/scenarios.md); the shipped ones live in
``hil_gateway/data/scenarios`` and are loaded by name (``load_scenario("test4")``).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from hil_gateway.resources import data_path
from hil_gateway.world.obstacles import ObstacleEvent
from hil_gateway.world.path import Path, Segment
from hil_gateway.world.speed import SpeedConfig, TimeLaw

REAR_REACH_M = 1.0
"""Obstacles stay visible until their far edge is this far behind the robot's centre, m."""


class ScenarioError(ValueError):
    """A scenario file is missing, malformed or has a non-physical value."""


@dataclass(frozen=True)
class WorldObstacle:
    """An obstacle of the scenario's world, placed along the path.

    Attributes: id, kind, s_m (near edge along the path, m), lateral_m (centre offset, left +, m),
    width_m (across the path), height_m, length_m (along the path), all in m.
    """

    id: str
    kind: str
    s_m: float
    lateral_m: float
    width_m: float
    height_m: float
    length_m: float

    def event(self, stamp_s: float) -> ObstacleEvent:
        """This obstacle as perception would report it at ``stamp_s``."""
        return ObstacleEvent(
            id=self.id,
            stamp_s=stamp_s,
            s_m=self.s_m,
            lateral_m=self.lateral_m,
            width_m=self.width_m,
            height_m=self.height_m,
            length_m=self.length_m,
            kind=self.kind,
        )


@dataclass(frozen=True)
class GradeSection:
    """A slope between s_start_m and s_end_m with linear ramps of ramp_m at both ends (grade in rad)."""

    s_start_m: float
    s_end_m: float
    grade_rad: float
    ramp_m: float = 1.0

    def at(self, s_m: float) -> float:
        """Grade at s_m, rad (positive uphill)."""
        if s_m <= self.s_start_m or s_m >= self.s_end_m:
            return 0.0
        ramp = max(self.ramp_m, 1e-6)
        w = min(1.0, (s_m - self.s_start_m) / ramp, (self.s_end_m - s_m) / ramp)
        return self.grade_rad * w


@dataclass(frozen=True)
class Reference:
    """Reference at one time: x* = [Px* m, Py* m, Ptheta* rad], plus what eqs 1-2 need.

    Attributes:
        x_ref: (3,) [X m, Y m, yaw rad] (yaw unwrapped along the path).
        s_m: reference arc length, m.
        speed_mps: reference speed along the path, m/s.
        curvature_1pm: signed curvature (left +), 1/m; eq 2's K = |curvature|.
        direction: eq 2's C_d = sign(curvature) in {-1, 0, 1} (see docs/controller.md, deviation D2).
    """

    x_ref: np.ndarray
    s_m: float
    speed_mps: float
    curvature_1pm: float
    direction: int


@dataclass
class Scenario:
    """One run's world and reference; see docs/scenarios.md for the file format."""

    name: str
    description: str
    controller: str
    duration_s: float
    surface: str
    origin: tuple[float, float, float]
    path: Path
    speed: SpeedConfig
    obstacles: list[WorldObstacle] = field(default_factory=list)
    grades: list[GradeSection] = field(default_factory=list)
    detection_range_m: float = 8.0
    initial_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wheel_radius_m: float = 0.1
    source: str = ""

    def __post_init__(self) -> None:
        s_stop = self.path.length_m if self.speed.stop_at_end else None
        self.time_law = TimeLaw(self.speed, self.duration_s + 5.0, s_stop_m=s_stop)

    # ---- reference ---------------------------------------------------------------------------
    def reference(self, t_s: float) -> Reference:
        """x*(t) on the nominal time law (no stop for obstacles; the controller adds those)."""
        return reference_from(self.path, self.time_law, t_s)

    def grade_at(self, s_m: float) -> float:
        """Road grade at arc length s_m, rad (positive uphill)."""
        return float(sum(g.at(s_m) for g in self.grades))

    @property
    def initial_state(self) -> np.ndarray:
        """(10,) plant state at t = 0: on the reference pose plus initial_offset, at the initial speed.

        initial_offset = (along_m, lateral_m, yaw_rad) relative to the reference pose at t = 0.
        """
        ref = self.reference(0.0)
        X, Y, psi = ref.x_ref
        da, dl, dpsi = self.initial_offset
        c, s = math.cos(psi), math.sin(psi)
        v0 = self.speed.initial_mps
        w0 = v0 / self.wheel_radius_m
        return np.array([X + c * da - s * dl, Y + s * da + c * dl, psi + dpsi, v0, 0.0, 0.0, w0, w0, w0, w0])

    # ---- perception ---------------------------------------------------------------------------
    def visible_obstacles(self, X_m: float, Y_m: float, psi_rad: float, t_s: float) -> list[ObstacleEvent]:
        """Obstacles a perception node on the robot would report at this pose.

        An obstacle is reported when its near edge is at most detection_range_m ahead of the robot's
        centre (along the path) and until its far edge is REAR_REACH_M behind it. ``psi_rad`` is part of
        the interface (a real sensor looks ahead along the heading) and does not change the result here.
        """
        del psi_rad
        s_robot, _ = self.path.project(X_m, Y_m)
        out = []
        for ob in self.obstacles:
            ahead = ob.s_m - s_robot
            if ahead <= self.detection_range_m and ob.s_m + ob.length_m >= s_robot - REAR_REACH_M:
                out.append(ob.event(t_s))
        return out


def reference_from(path: Path, law: TimeLaw, t_s: float) -> Reference:
    """Reference at t_s from a path and a time law."""
    s = float(law.s_at(t_s))
    X, Y, psi = path.pose_at(s)
    k = float(path.curvature_at(s))
    return Reference(
        x_ref=np.array([X, Y, psi]),
        s_m=s,
        speed_mps=float(law.v_at(t_s)),
        curvature_1pm=k,
        direction=int(np.sign(k)) if abs(k) > 1e-9 else 0,
    )


def curvature_from_reference(t_s: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Eq 2: K = |Px' Py'' - Px'' Py'| / (Px'^2 + Py'^2)^(3/2), by finite differences on samples."""
    dx = np.gradient(px, t_s)
    dy = np.gradient(py, t_s)
    ddx = np.gradient(dx, t_s)
    ddy = np.gradient(dy, t_s)
    return np.abs(dx * ddy - ddx * dy) / np.maximum(dx**2 + dy**2, 1e-12) ** 1.5


# ---- loading -------------------------------------------------------------------------------------

_TOP_KEYS = {
    "name",
    "description",
    "controller",
    "duration_s",
    "surface",
    "detection_range_m",
    "origin",
    "start",
    "speed",
    "path",
    "obstacles",
    "grades",
}


def _num(
    t: dict[str, Any], key: str, where: str, default: float | None = None, positive: bool = False
) -> float:
    if key not in t:
        if default is None:
            raise ScenarioError(f"{where}: missing key {key!r}")
        return float(default)
    v = t[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ScenarioError(f"{where}: {key} must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise ScenarioError(f"{where}: {key} must be > 0, got {v!r}")
    return float(v)


def _check_keys(t: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(t) - allowed)
    if unknown:
        raise ScenarioError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def scenario_path(name_or_path: str | FsPath) -> FsPath:
    """File of a shipped scenario name ("test1") or the given path."""
    p = FsPath(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    return data_path("scenarios", f"{name_or_path}.toml")


def shipped_scenarios() -> list[str]:
    """Names of the scenarios shipped in hil_gateway/data/scenarios."""
    return sorted(p.stem for p in data_path("scenarios").glob("*.toml"))


def load_scenario(name_or_path: str | FsPath, wheel_radius_m: float = 0.1) -> Scenario:
    """Load a scenario by shipped name or file path; ScenarioError names the offending key."""
    p = scenario_path(name_or_path)
    src = str(p)
    try:
        with open(p, "rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise ScenarioError(f"no scenario {name_or_path!r} (shipped: {shipped_scenarios()})") from None
    except OSError as e:
        raise ScenarioError(f"{src}: cannot read: {e}") from e
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{src}: not valid TOML: {e}") from e
    return scenario_from_dict(doc, src, wheel_radius_m)


def scenario_from_dict(doc: dict[str, Any], src: str = "<dict>", wheel_radius_m: float = 0.1) -> Scenario:
    """Build and validate a Scenario from a parsed TOML document."""
    _check_keys(doc, _TOP_KEYS, src)
    name = doc.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{src}: 'name' must be a non-empty string")
    controller = doc.get("controller", "no1")
    if controller not in ("no1", "no2"):
        raise ScenarioError(f"{src}: controller must be 'no1' or 'no2', got {controller!r}")
    surface = doc.get("surface", "dry_asphalt")
    if not isinstance(surface, str):
        raise ScenarioError(f"{src}: surface must be a string")

    origin_t = doc.get("origin", {})
    _check_keys(origin_t, {"lat_deg", "lon_deg", "height_m"}, f"{src} [origin]")
    origin = (
        _num(origin_t, "lat_deg", f"{src} [origin]", 39.970),
        _num(origin_t, "lon_deg", f"{src} [origin]", 116.316),
        _num(origin_t, "height_m", f"{src} [origin]", 50.0),
    )
    if not (-90.0 <= origin[0] <= 90.0 and -180.0 <= origin[1] <= 180.0):
        raise ScenarioError(f"{src} [origin]: lat_deg/lon_deg out of range")

    start_t = doc.get("start", {})
    start_keys = {"x_m", "y_m", "heading_deg", "along_offset_m", "lateral_offset_m", "yaw_offset_deg"}
    _check_keys(start_t, start_keys, f"{src} [start]")
    w = f"{src} [start]"
    x0, y0 = _num(start_t, "x_m", w, 0.0), _num(start_t, "y_m", w, 0.0)
    heading0 = math.radians(_num(start_t, "heading_deg", w, 0.0))
    offset = (
        _num(start_t, "along_offset_m", w, 0.0),
        _num(start_t, "lateral_offset_m", w, 0.0),
        math.radians(_num(start_t, "yaw_offset_deg", w, 0.0)),
    )

    speed_t = doc.get("speed", {})
    speed_keys = {"cruise_mps", "initial_mps", "accel_mps2", "decel_mps2", "stop_at_end"}
    _check_keys(speed_t, speed_keys, f"{src} [speed]")
    w = f"{src} [speed]"
    stop_at_end = speed_t.get("stop_at_end", True)
    if not isinstance(stop_at_end, bool):
        raise ScenarioError(f"{w}: stop_at_end must be true or false")
    speed = SpeedConfig(
        cruise_mps=_num(speed_t, "cruise_mps", w, 1.0),
        initial_mps=_num(speed_t, "initial_mps", w, speed_t.get("cruise_mps", 1.0)),
        accel_mps2=_num(speed_t, "accel_mps2", w, 0.5),
        decel_mps2=_num(speed_t, "decel_mps2", w, 0.5),
        stop_at_end=stop_at_end,
    )
    try:
        speed.validate()
    except ValueError as e:
        raise ScenarioError(f"{w}: {e}") from None

    segs_t = doc.get("path")
    if not isinstance(segs_t, list) or not segs_t:
        raise ScenarioError(f"{src}: needs at least one [[path]] segment")
    segments = []
    for i, st in enumerate(segs_t):
        w = f"{src} [[path]] #{i + 1}"
        if not isinstance(st, dict):
            raise ScenarioError(f"{w}: must be a table")
        seg_keys = {"type", "length_m", "radius_m", "angle_deg", "offset_m"}
        _check_keys(st, seg_keys | {"free_width_left_m", "free_width_right_m"}, w)
        free = [_num(st, k, w) if k in st else None for k in ("free_width_left_m", "free_width_right_m")]
        seg = Segment(
            type=str(st.get("type", "")),
            length_m=_num(st, "length_m", w, 0.0),
            radius_m=_num(st, "radius_m", w, 0.0),
            angle_deg=_num(st, "angle_deg", w, 0.0),
            offset_m=_num(st, "offset_m", w, 0.0),
            free_width_left_m=free[0],
            free_width_right_m=free[1],
        )
        try:
            seg.validate()
        except ValueError as e:
            raise ScenarioError(f"{w}: {e}") from None
        segments.append(seg)
    path = Path(segments, x0, y0, heading0)

    obstacles = []
    ob_keys = {"id", "kind", "s_m", "lateral_m", "width_m", "height_m", "length_m"}
    for i, ot in enumerate(doc.get("obstacles", [])):
        w = f"{src} [[obstacles]] #{i + 1}"
        if not isinstance(ot, dict):
            raise ScenarioError(f"{w}: must be a table")
        _check_keys(ot, ob_keys, w)
        ob = WorldObstacle(
            id=str(ot.get("id", f"obstacle{i + 1}")),
            kind=str(ot.get("kind", "box")),
            s_m=_num(ot, "s_m", w),
            lateral_m=_num(ot, "lateral_m", w, 0.0),
            width_m=_num(ot, "width_m", w, positive=True),
            height_m=_num(ot, "height_m", w, positive=True),
            length_m=_num(ot, "length_m", w, 0.5, positive=True),
        )
        if not 0.0 <= ob.s_m <= path.length_m:
            raise ScenarioError(f"{w}: s_m {ob.s_m} outside the path [0, {path.length_m:.2f}]")
        obstacles.append(ob)
    if len({o.id for o in obstacles}) != len(obstacles):
        raise ScenarioError(f"{src}: obstacle ids must be unique")

    grades = []
    for i, gt in enumerate(doc.get("grades", [])):
        w = f"{src} [[grades]] #{i + 1}"
        _check_keys(gt, {"s_start_m", "s_end_m", "grade_deg", "ramp_m"}, w)
        g = GradeSection(
            s_start_m=_num(gt, "s_start_m", w),
            s_end_m=_num(gt, "s_end_m", w),
            grade_rad=math.radians(_num(gt, "grade_deg", w)),
            ramp_m=_num(gt, "ramp_m", w, 1.0, positive=True),
        )
        if g.s_end_m <= g.s_start_m:
            raise ScenarioError(f"{w}: s_end_m must be > s_start_m")
        if abs(g.grade_rad) > math.radians(27.0):
            raise ScenarioError(f"{w}: grade beyond the robot's 27 deg climb limit (Table 1)")
        grades.append(g)

    duration = _num(doc, "duration_s", src, positive=True)
    det = _num(doc, "detection_range_m", src, 8.0, positive=True)
    return Scenario(
        name=name,
        description=str(doc.get("description", "")),
        controller=controller,
        duration_s=duration,
        surface=surface,
        origin=origin,
        path=path,
        speed=speed,
        obstacles=obstacles,
        grades=grades,
        detection_range_m=det,
        initial_offset=offset,
        wheel_radius_m=wheel_radius_m,
        source=src,
    )
