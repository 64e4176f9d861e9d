"""Scenarios: the world (path, obstacles, grade, surface) and the reference x*(t) of one run.

A scenario is a TOML file (schema: docs/scenarios.md); the shipped ones live in
``hil_gateway/data/scenarios`` and are loaded by name (``load_scenario("test4")``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from hil_gateway.errors import ConfigError
from hil_gateway.resources import data_path
from hil_gateway.tomlconf import Table, read_toml
from hil_gateway.world.obstacles import ObstacleEvent
from hil_gateway.world.path import Path, Segment
from hil_gateway.world.speed import SpeedConfig, TimeLaw

REAR_REACH_M = 1.0
"""Obstacles stay visible until their far edge is this far behind the robot's centre, m."""


class ScenarioError(ConfigError):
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
        return ObstacleEvent(stamp_s=stamp_s, **asdict(self))  # its fields are all the event's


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


_CLIMB_LIMIT = "the robot's 27 deg climb limit, Table 1"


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
    """Load a scenario by shipped name or file path; ScenarioError names the file, the table and the key."""
    p = scenario_path(name_or_path)
    if not p.exists():
        raise ScenarioError(f"no scenario {str(name_or_path)!r} (shipped: {shipped_scenarios()})")
    return scenario_from_dict(read_toml(p, ScenarioError), p, wheel_radius_m)


def scenario_from_dict(
    doc: dict[str, Any], src: str | FsPath | None = None, wheel_radius_m: float = 0.1
) -> Scenario:
    """Build and validate a Scenario from a parsed TOML document (``src``: its file, for the errors)."""
    top = Table(doc, file=src, error=ScenarioError)
    top.check_keys(_TOP_KEYS)
    name = top.text("name", nonempty=True)
    controller = top.choice("controller", ("no1", "no2"), "no1")
    surface = top.text("surface", "dry_asphalt")

    t = top.table("origin")
    t.check_keys({"lat_deg", "lon_deg", "height_m"})
    origin = (
        t.number("lat_deg", 39.970, ge=-90.0, le=90.0),
        t.number("lon_deg", 116.316, ge=-180.0, le=180.0),
        t.number("height_m", 50.0),
    )

    t = top.table("start")
    t.check_keys({"x_m", "y_m", "heading_deg", "along_offset_m", "lateral_offset_m", "yaw_offset_deg"})
    x0, y0 = t.number("x_m", 0.0), t.number("y_m", 0.0)
    heading0 = math.radians(t.number("heading_deg", 0.0))
    offset = (
        t.number("along_offset_m", 0.0),
        t.number("lateral_offset_m", 0.0),
        math.radians(t.number("yaw_offset_deg", 0.0)),
    )

    t = top.table("speed")
    t.check_keys({"cruise_mps", "initial_mps", "accel_mps2", "decel_mps2", "stop_at_end"})
    stop_at_end = t.flag("stop_at_end", True)
    cruise = t.number("cruise_mps", 1.0)
    speed = SpeedConfig(
        cruise_mps=cruise,
        initial_mps=t.number("initial_mps", cruise),
        accel_mps2=t.number("accel_mps2", 0.5),
        decel_mps2=t.number("decel_mps2", 0.5),
        stop_at_end=stop_at_end,
    )
    try:
        speed.validate()
    except ValueError as e:
        raise t.fail(None, str(e)) from None

    segments = []
    for t in top.tables("path"):
        t.check_keys(
            {
                "type",
                "length_m",
                "radius_m",
                "angle_deg",
                "offset_m",
                "free_width_left_m",
                "free_width_right_m",
            }
        )
        free = [t.number(k) if k in t else None for k in ("free_width_left_m", "free_width_right_m")]
        seg = Segment(
            type=str(t.get("type", "")),
            length_m=t.number("length_m", 0.0),
            radius_m=t.number("radius_m", 0.0),
            angle_deg=t.number("angle_deg", 0.0),
            offset_m=t.number("offset_m", 0.0),
            free_width_left_m=free[0],
            free_width_right_m=free[1],
        )
        try:
            seg.validate()
        except ValueError as e:
            raise t.fail(None, str(e)) from None
        segments.append(seg)
    if not segments:
        raise top.fail("path", "needs at least one [[path]] segment")
    path = Path(segments, x0, y0, heading0)

    obstacles = []
    for i, t in enumerate(top.tables("obstacles")):
        t.check_keys({"id", "kind", "s_m", "lateral_m", "width_m", "height_m", "length_m"})
        ob = WorldObstacle(
            id=str(t.get("id", f"obstacle{i + 1}")),
            kind=str(t.get("kind", "box")),
            s_m=t.number("s_m"),
            lateral_m=t.number("lateral_m", 0.0),
            width_m=t.number("width_m", gt=0.0),
            height_m=t.number("height_m", gt=0.0),
            length_m=t.number("length_m", 0.5, gt=0.0),
        )
        if not 0.0 <= ob.s_m <= path.length_m:
            raise t.fail("s_m", f"{ob.s_m} outside the path [0, {path.length_m:.2f}]")
        obstacles.append(ob)
    if len({o.id for o in obstacles}) != len(obstacles):
        raise top.fail("obstacles", "obstacle ids must be unique")

    grades = []
    for t in top.tables("grades"):
        t.check_keys({"s_start_m", "s_end_m", "grade_deg", "ramp_m"})
        g = GradeSection(
            s_start_m=t.number("s_start_m"),
            s_end_m=t.number("s_end_m"),
            grade_rad=math.radians(t.number("grade_deg", ge=-27.0, le=27.0, note=_CLIMB_LIMIT)),
            ramp_m=t.number("ramp_m", 1.0, gt=0.0),
        )
        if g.s_end_m <= g.s_start_m:
            raise t.fail("s_end_m", "must be > s_start_m")
        grades.append(g)

    return Scenario(
        name=name,
        description=str(top.get("description", "")),
        controller=controller,
        duration_s=top.number("duration_s", gt=0.0),
        surface=surface,
        origin=origin,
        path=path,
        speed=speed,
        obstacles=obstacles,
        grades=grades,
        detection_range_m=top.number("detection_range_m", 8.0, gt=0.0),
        initial_offset=offset,
        wheel_radius_m=wheel_radius_m,
        source=str(src) if src is not None else "<dict>",
    )
