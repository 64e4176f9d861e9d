"""Robot parameters (paper Table 1 plus what the paper leaves out), loaded from ``data/robot.toml``.

All fields are SI (m, kg, s, rad, N, N m). ``docs/model.md`` justifies every value.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil_gateway.errors import ConfigError
from hil_gateway.resources import data_path
from hil_gateway.tomlconf import Table, read_toml

GRAVITY_MPS2 = 9.81


class RobotParamsError(ConfigError):
    """A robot parameter file is missing a key, has an unknown key or an invalid value."""


@dataclass(frozen=True)
class BurckhardtSurface:
    """Burckhardt friction curve mu(s) = c1 (1 - exp(-c2 s)) - c3 s (eq 6, corrected), s = resultant slip."""

    name: str
    c1: float
    c2: float
    c3: float

    @property
    def peak_slip(self) -> float:
        """Slip s* where mu peaks: d mu/ds = 0 -> s* = ln(c1 c2 / c3) / c2 (inf when c3 = 0)."""
        if self.c3 <= 0.0:
            return math.inf
        return math.log(self.c1 * self.c2 / self.c3) / self.c2

    def mu(self, s: float) -> float:
        """Friction coefficient at resultant slip s (plain float, no cap)."""
        return self.c1 * (1.0 - math.exp(-self.c2 * s)) - self.c3 * s


@dataclass(frozen=True)
class LegParams:
    """Stewart leg geometry and cylinder limits (see ``stewart.py`` for the frame)."""

    base_radius_m: float
    platform_radius_m: float
    base_half_angle_rad: float
    platform_half_angle_rad: float
    nominal_height_m: float
    stroke_min_m: float
    stroke_max_m: float
    cylinder_speed_max_mps: float
    steer_max_rad: float
    joint_angle_max_rad: float
    cylinder_diameter_m: float


@dataclass(frozen=True)
class RobotParams:
    """Every model parameter. Wheel numbering W1 FL, W2 RL, W3 FR, W4 RR (docs/architecture.md)."""

    # body
    mass_kg: float
    length_m: float
    width_m: float
    height_m: float
    yaw_inertia_kgm2: float
    wheelbase_m: float
    track_nominal_m: float
    track_stretch_max_m: float
    clearance_nominal_m: float
    raise_max_m: float
    lateral_clearance_m: float
    max_climb_rad: float
    max_speed_mps: float
    # wheel + drive train
    wheel_radius_m: float
    wheel_width_m: float
    hub_inertia_kgm2: float
    motor_rotor_inertia_kgm2: float
    gear_ratio: float
    gear_efficiency: float
    motor_torque_max_nm: float
    viscous_nms: float
    coulomb_nm: float
    coulomb_smoothing_radps: float
    # tire
    v_min_mps: float
    slip_cap: float
    smooth_eps_mps: float
    smooth_eps_slip: float
    surfaces: dict[str, BurckhardtSurface]
    leg: LegParams
    gravity_mps2: float = GRAVITY_MPS2

    # ---- derived quantities -------------------------------------------------------------------
    @property
    def k_motor(self) -> float:
        """k_i in T_e = k_i u_i (eq 5): wheel torque per motor-shaft torque = ratio x efficiency."""
        return self.gear_ratio * self.gear_efficiency

    @property
    def wheel_inertia_kgm2(self) -> float:
        """J_w (eq 5): hub + rotor reflected through the reducer (rotor x ratio^2 dominates)."""
        return self.hub_inertia_kgm2 + self.motor_rotor_inertia_kgm2 * self.gear_ratio**2

    @property
    def track_max_m(self) -> float:
        """Widest track d0 + Delta d_max, m."""
        return self.track_nominal_m + self.track_stretch_max_m

    @property
    def clearance_max_m(self) -> float:
        """Body underside height at full raise, m."""
        return self.clearance_nominal_m + self.raise_max_m

    @property
    def static_wheel_load_n(self) -> float:
        """F_z per wheel on the flat: m g / 4 (CoG at the centre of the wheel rectangle), N."""
        return self.mass_kg * self.gravity_mps2 / 4.0

    def required_track_m(self, obstacle_width_m: float) -> float:
        """Track (centre to centre) at which the wheels straddle an obstacle with the lateral clearance."""
        return obstacle_width_m + self.wheel_width_m + 2.0 * self.lateral_clearance_m

    def inner_gap_m(self, track_m: float) -> float:
        """Free width between the inner flanks of a left and a right wheel at track ``track_m``."""
        return track_m - self.wheel_width_m

    def wheel_positions_m(self, track_m: float) -> tuple[tuple[float, float], ...]:
        """Body coordinates (x_i, y_i) of W1..W4 for track width ``track_m``."""
        a, b = self.wheelbase_m / 2.0, track_m / 2.0
        return ((a, b), (-a, b), (a, -b), (-a, -b))

    def surface(self, name: str) -> BurckhardtSurface:
        """The Burckhardt set ``name``; RobotParamsError listing the known names otherwise."""
        try:
            return self.surfaces[name]
        except KeyError:
            raise RobotParamsError(
                f"unknown surface {name!r}; known: {sorted(self.surfaces)}", table="tire.surfaces"
            ) from None


# ---- loading -------------------------------------------------------------------------------------

_BODY_KEYS = {
    "mass_kg": "mass_kg",
    "length_m": "length_m",
    "width_m": "width_m",
    "height_m": "height_m",
    "yaw_inertia_kgm2": "yaw_inertia_kgm2",
    "wheelbase_m": "wheelbase_m",
    "track_nominal_m": "track_nominal_m",
    "track_stretch_max_m": "track_stretch_max_m",
    "clearance_nominal_m": "clearance_nominal_m",
    "raise_max_m": "raise_max_m",
    "lateral_clearance_m": "lateral_clearance_m",
}
_WHEEL_KEYS = (
    "radius_m",
    "width_m",
    "hub_inertia_kgm2",
    "motor_rotor_inertia_kgm2",
    "gear_ratio",
    "gear_efficiency",
    "motor_torque_max_nm",
    "viscous_nms",
    "coulomb_nm",
    "coulomb_smoothing_radps",
)
_TIRE_KEYS = ("v_min_mps", "slip_cap", "smooth_eps_mps", "smooth_eps_slip")
_LEG_KEYS = (
    "base_radius_m",
    "platform_radius_m",
    "base_half_angle_deg",
    "platform_half_angle_deg",
    "nominal_height_m",
    "stroke_min_m",
    "stroke_max_m",
    "cylinder_speed_max_mps",
    "steer_max_deg",
    "joint_angle_max_deg",
    "cylinder_diameter_m",
)
# bounds of the keys that need not be > 0
_BOUNDS: dict[str, dict[str, float]] = {
    "stroke_min_m": {"lt": 0.0},
    "c3": {"ge": 0.0},
    "coulomb_nm": {"ge": 0.0},
    "viscous_nms": {"ge": 0.0},
    "gear_efficiency": {"gt": 0.0, "le": 1.0},
    "slip_cap": {"gt": 0.0, "le": 1.0},
}
_NOTES = {"stroke_min_m": "the nominal pose lies inside the stroke: stroke_min_m < 0 < stroke_max_m"}


def _take(t: Table, keys: Iterable[str], tables: tuple[str, ...] = ()) -> dict[str, float]:
    """Exactly ``keys`` of ``t`` as finite floats within their bounds; ``tables``: allowed sub-tables."""
    keys = tuple(keys)
    t.check_keys([*keys, *tables])
    return {k: t.number(k, **_BOUNDS.get(k, {"gt": 0.0}), note=_NOTES.get(k, "")) for k in keys}


def load_robot_params(path: str | Path | None = None) -> RobotParams:
    """Load and validate a robot parameter file (default: the shipped ``data/robot.toml``).

    Raises RobotParamsError (a ConfigError) naming the file, the table and the key on any bad value.
    """
    p = Path(path) if path is not None else data_path("robot.toml")
    return robot_params_from_dict(read_toml(p, RobotParamsError), p)


def robot_params_from_dict(raw: dict[str, Any], src: str | Path | None = None) -> RobotParams:
    """Validate a robot parameter document (the parsed ``robot.toml``: tables body, wheel, tire, leg).

    Raises RobotParamsError naming ``src``, the table and the key on any bad value.
    """
    doc = Table(raw, file=src, error=RobotParamsError)
    doc.check_keys(("body", "wheel", "tire", "leg"), what="table")

    body = _take(doc.table("body", required=True), [*_BODY_KEYS, "max_climb_deg", "max_speed_kmh"])
    wheel = _take(doc.table("wheel", required=True), _WHEEL_KEYS)
    tire_t = doc.table("tire", required=True)
    tire = _take(tire_t, _TIRE_KEYS, tables=("surfaces",))
    leg_t = doc.table("leg", required=True)
    leg = _take(leg_t, _LEG_KEYS)

    surf_t = tire_t.table("surfaces")
    if not surf_t.raw:
        raise surf_t.fail(None, "no surface: give at least one [tire.surfaces.NAME] table")
    surfaces: dict[str, BurckhardtSurface] = {}
    for name in surf_t.raw:
        c = _take(surf_t.table(name), ("c1", "c2", "c3"))
        surfaces[name] = BurckhardtSurface(name=name, c1=c["c1"], c2=c["c2"], c3=c["c3"])

    if leg["nominal_height_m"] + leg["stroke_min_m"] <= 0.0:
        raise leg_t.fail(
            "stroke_min_m", "shortens the cylinders to zero length (nominal_height_m + stroke_min_m)"
        )

    return RobotParams(
        **{attr: body[k] for k, attr in _BODY_KEYS.items()},
        max_climb_rad=math.radians(body["max_climb_deg"]),
        max_speed_mps=body["max_speed_kmh"] / 3.6,
        wheel_radius_m=wheel["radius_m"],
        wheel_width_m=wheel["width_m"],
        hub_inertia_kgm2=wheel["hub_inertia_kgm2"],
        motor_rotor_inertia_kgm2=wheel["motor_rotor_inertia_kgm2"],
        gear_ratio=wheel["gear_ratio"],
        gear_efficiency=wheel["gear_efficiency"],
        motor_torque_max_nm=wheel["motor_torque_max_nm"],
        viscous_nms=wheel["viscous_nms"],
        coulomb_nm=wheel["coulomb_nm"],
        coulomb_smoothing_radps=wheel["coulomb_smoothing_radps"],
        v_min_mps=tire["v_min_mps"],
        slip_cap=tire["slip_cap"],
        smooth_eps_mps=tire["smooth_eps_mps"],
        smooth_eps_slip=tire["smooth_eps_slip"],
        surfaces=surfaces,
        leg=LegParams(
            base_radius_m=leg["base_radius_m"],
            platform_radius_m=leg["platform_radius_m"],
            base_half_angle_rad=math.radians(leg["base_half_angle_deg"]),
            platform_half_angle_rad=math.radians(leg["platform_half_angle_deg"]),
            nominal_height_m=leg["nominal_height_m"],
            stroke_min_m=leg["stroke_min_m"],
            stroke_max_m=leg["stroke_max_m"],
            cylinder_speed_max_mps=leg["cylinder_speed_max_mps"],
            steer_max_rad=math.radians(leg["steer_max_deg"]),
            joint_angle_max_rad=math.radians(leg["joint_angle_max_deg"]),
            cylinder_diameter_m=leg["cylinder_diameter_m"],
        ),
    )
