"""Plant profiles: how the emulated robot differs from the controller's model (docs/plant-emulator.md).

A profile is a TOML file (shipped: ``plant_emulator/data/plants/*.toml``) with the tables

========== ==========================================================================================
table      what it changes
========== ==========================================================================================
[params]   scale factors on robot.toml: mass, yaw inertia, wheel inertia J_w, gear efficiency, friction
[tire]     scale factors on the Burckhardt coefficients c1, c2, c3 of every surface (eq 6)
[drive]    torque loop: first-order lag, torque ripple; encoder counts per motor revolution
[cylinder] cylinder speed scale and first-order position-loop lag
[ins]      SPAN INS errors: latency, first-order Gauss-Markov position / velocity / attitude errors
[sim]      ``io``: what ``hil-gateway sim`` feeds the controller ("direct": the true state, torques act
           at once, as before profiles existed; "emulated": the emulator's drive and sensor models and
           the gateway's estimator)
========== ==========================================================================================

Every key is optional; a missing key takes the ideal value (scale 1, no lag, no noise), so ``ideal``
is today's exact plant. Unknown tables or keys and bad values raise :class:`PlantProfileError` naming
the file, table and key. Inside, everything is SI (the file's ``*_deg`` keys become rad).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil_gateway.errors import ConfigError
from hil_gateway.model.params import BurckhardtSurface, RobotParams
from hil_gateway.tomlconf import read_toml
from plant_emulator.ins import InsErrors

DEFAULT_PLANT_PROFILE = "bitnaza"
"""Profile of ``hil-gateway sim``, ``hil-gateway demo`` and ``plant-emulator run`` without ``--plant``.

"bitnaza": the realistic plant (parameters off nominal, drive lag and ripple, encoders, cylinder loop,
SPAN-CPT errors and latency) is the default everywhere; "ideal" (the controller's own model with perfect
sensors) is for regressions only."""

PLANTS_DIR = Path(__file__).resolve().parent / "data" / "plants"

SIM_IO_MODES = ("direct", "emulated")


class PlantProfileError(ConfigError):
    """A plant profile cannot be found, is not valid TOML, or has an unknown key or a bad value."""


@dataclass(frozen=True)
class ParamsMismatch:
    """Scale factors applied to the controller's robot.toml to get the plant's parameters (> 0).

    ``wheel_inertia_scale`` scales both parts of J_w (hub and reflected rotor inertia).
    """

    mass_scale: float = 1.0
    yaw_inertia_scale: float = 1.0
    wheel_inertia_scale: float = 1.0
    gear_efficiency_scale: float = 1.0
    viscous_scale: float = 1.0
    coulomb_scale: float = 1.0


@dataclass(frozen=True)
class TireMismatch:
    """Scale factors on the Burckhardt coefficients of every surface (c3 may be scaled to 0)."""

    c1_scale: float = 1.0
    c2_scale: float = 1.0
    c3_scale: float = 1.0


@dataclass(frozen=True)
class DriveImperfections:
    """Wheel drive torque loop and encoder.

    Attributes:
        torque_time_constant_s: first-order lag of the produced torque behind the slewed set-point, s
            (0: none).
        torque_ripple_fraction: relative torque ripple amplitude (produced = T (1 + a sin(n theta + phi))).
        torque_ripple_per_rev: ripple cycles n per motor revolution theta (integer >= 1).
        encoder_counts_per_rev: motor encoder counts per revolution (0: the bus scaling [can.drives]).
    """

    torque_time_constant_s: float = 0.0
    torque_ripple_fraction: float = 0.0
    torque_ripple_per_rev: int = 1
    encoder_counts_per_rev: int = 0


@dataclass(frozen=True)
class CylinderImperfections:
    """Electric cylinders: ``speed_scale`` on robot.toml's velocity limit, ``time_constant_s`` of the
    position loop (first order below the velocity limit; 0: the cylinder runs at the limit to its target)."""

    speed_scale: float = 1.0
    time_constant_s: float = 0.0


@dataclass(frozen=True)
class SimOptions:
    """What ``hil-gateway sim`` does with the profile: ``io`` in :data:`SIM_IO_MODES`."""

    io: str = "direct"


# file schema: table -> key -> (dataclass field, kind); kinds: "scale" (> 0), "scale0" (>= 0),
# "time" (>= 0 s), "fraction" ([0, 1)), "count" (integer >= 1), "count0" (integer >= 0), "deg" (>= 0,
# converted to rad), "io" (one of SIM_IO_MODES)
_SCHEMA: dict[str, tuple[type, dict[str, tuple[str, str]]]] = {
    "params": (
        ParamsMismatch,
        {k: (k, "scale") for k in (f.name for f in dataclasses.fields(ParamsMismatch))},
    ),
    "tire": (
        TireMismatch,
        {
            "c1_scale": ("c1_scale", "scale"),
            "c2_scale": ("c2_scale", "scale"),
            "c3_scale": ("c3_scale", "scale0"),
        },
    ),
    "drive": (
        DriveImperfections,
        {
            "torque_time_constant_s": ("torque_time_constant_s", "time"),
            "torque_ripple_fraction": ("torque_ripple_fraction", "fraction"),
            "torque_ripple_per_rev": ("torque_ripple_per_rev", "count"),
            "encoder_counts_per_rev": ("encoder_counts_per_rev", "count0"),
        },
    ),
    "cylinder": (
        CylinderImperfections,
        {"speed_scale": ("speed_scale", "scale"), "time_constant_s": ("time_constant_s", "time")},
    ),
    "ins": (
        InsErrors,
        {
            "latency_s": ("latency_s", "time"),
            "position_rms_m": ("position_rms_m", "scale0"),
            "position_correlation_s": ("position_correlation_s", "time"),
            "velocity_rms_mps": ("velocity_rms_mps", "scale0"),
            "velocity_correlation_s": ("velocity_correlation_s", "time"),
            "roll_pitch_rms_deg": ("roll_pitch_rms_rad", "deg"),
            "roll_pitch_correlation_s": ("roll_pitch_correlation_s", "time"),
            "heading_rms_deg": ("heading_rms_rad", "deg"),
            "heading_correlation_s": ("heading_correlation_s", "time"),
        },
    ),
    "sim": (SimOptions, {"io": ("io", "io")}),
}
_TOP_KEYS = {"name", "description"}
MAX_LATENCY_S = 1.0


def _value(v: Any, kind: str, where: str) -> Any:
    """Checked value of one key (``where`` = "file: [table] key" for the message)."""
    if kind == "io":
        if v not in SIM_IO_MODES:
            raise PlantProfileError(f"{where} must be one of {SIM_IO_MODES}, got {v!r}")
        return v
    if kind in ("count", "count0"):
        lo = 1 if kind == "count" else 0
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise PlantProfileError(f"{where} must be an integer >= {lo}, got {v!r}")
        return v
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise PlantProfileError(f"{where} must be a finite number, got {v!r}")
    v = float(v)
    if kind == "scale" and not v > 0:
        raise PlantProfileError(f"{where} must be > 0, got {v!r}")
    if kind in ("scale0", "time", "deg") and v < 0:
        raise PlantProfileError(f"{where} must be >= 0, got {v!r}")
    if kind == "fraction" and not 0.0 <= v < 1.0:
        raise PlantProfileError(f"{where} must be in [0, 1), got {v!r}")
    return math.radians(v) if kind == "deg" else v


@dataclass(frozen=True)
class PlantProfile:
    """One plant profile (see the module docstring). Build with :func:`load_plant_profile`."""

    name: str
    description: str = ""
    source: str = ""
    params: ParamsMismatch = field(default_factory=ParamsMismatch)
    tire: TireMismatch = field(default_factory=TireMismatch)
    drive: DriveImperfections = field(default_factory=DriveImperfections)
    cylinder: CylinderImperfections = field(default_factory=CylinderImperfections)
    ins: InsErrors = field(default_factory=InsErrors)
    sim: SimOptions = field(default_factory=SimOptions)
    raw: dict = field(default_factory=dict, compare=False, repr=False)  # the file's tables, for overrides

    # ---- building -------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, doc: dict[str, Any], source: str = "<dict>", default_name: str = "") -> PlantProfile:
        """Validate a parsed profile document; errors name ``source``, the table and the key."""
        unknown = sorted(k for k in doc if k not in _TOP_KEYS and k not in _SCHEMA)
        if unknown:
            raise PlantProfileError(
                f"{source}: unknown table(s) or key(s) {unknown}; tables: {sorted(_SCHEMA)}, "
                f"keys: {sorted(_TOP_KEYS)}"
            )
        name = doc.get("name", default_name)
        description = doc.get("description", "")
        for key, v in (("name", name), ("description", description)):
            if not isinstance(v, str):
                raise PlantProfileError(f"{source}: {key} must be a string, got {v!r}")
        parts: dict[str, Any] = {}
        for table, (klass, keys) in _SCHEMA.items():
            t = doc.get(table, {})
            if not isinstance(t, dict):
                raise PlantProfileError(f"{source}: [{table}] must be a table")
            bad = sorted(set(t) - set(keys))
            if bad:
                raise PlantProfileError(f"{source}: [{table}] unknown key(s) {bad}; allowed: {sorted(keys)}")
            values = {
                attr: _value(t[k], kind, f"{source}: [{table}] {k}")
                for k, (attr, kind) in keys.items()
                if k in t
            }
            parts[table] = klass(**values)
        if parts["ins"].latency_s > MAX_LATENCY_S:
            raise PlantProfileError(
                f"{source}: [ins] latency_s must be <= {MAX_LATENCY_S} s, got {parts['ins'].latency_s!r}"
            )
        return cls(
            name=name or "custom", description=description, source=source, raw=copy.deepcopy(doc), **parts
        )

    def with_overrides(self, overrides: dict[str, Any]) -> PlantProfile:
        """A copy with ``{"table.key": value}`` replaced (file units, e.g. ``"ins.heading_rms_deg"``),
        validated like a file. For campaigns: ``profile.with_overrides({"params.mass_scale": 1.1})``."""
        doc = copy.deepcopy(self.raw)
        for dotted, value in overrides.items():
            table, sep, key = str(dotted).partition(".")
            if not sep or not key:
                raise PlantProfileError(f"{self.source}: override {dotted!r} must be 'table.key'")
            if table not in _SCHEMA:
                raise PlantProfileError(f"{self.source}: override {dotted!r}: unknown table [{table}]")
            if key not in _SCHEMA[table][1]:
                allowed = sorted(_SCHEMA[table][1])
                raise PlantProfileError(
                    f"{self.source}: override {dotted!r}: unknown key; allowed: {allowed}"
                )
            doc.setdefault(table, {})[key] = value
        keys = ", ".join(sorted(overrides))
        return PlantProfile.from_dict(doc, f"{self.source} (overrides: {keys})", self.name)

    # ---- applying -------------------------------------------------------------------------------
    def plant_params(self, params: RobotParams) -> RobotParams:
        """The plant's parameters: ``params`` (the controller's) with [params], [tire] and the cylinder
        speed scale applied. Unchanged (the same object) when every factor is 1."""
        pm, tm = self.params, self.tire
        if pm == ParamsMismatch() and tm == TireMismatch() and self.cylinder.speed_scale == 1.0:
            return params
        efficiency = params.gear_efficiency * pm.gear_efficiency_scale
        if not 0.0 < efficiency <= 1.0:
            raise PlantProfileError(
                f"{self.source}: [params] gear_efficiency_scale makes the gear efficiency {efficiency:g} "
                "(must be in (0, 1])"
            )
        surfaces = {
            n: BurckhardtSurface(n, s.c1 * tm.c1_scale, s.c2 * tm.c2_scale, s.c3 * tm.c3_scale)
            for n, s in params.surfaces.items()
        }
        leg = dataclasses.replace(
            params.leg, cylinder_speed_max_mps=params.leg.cylinder_speed_max_mps * self.cylinder.speed_scale
        )
        return dataclasses.replace(
            params,
            mass_kg=params.mass_kg * pm.mass_scale,
            yaw_inertia_kgm2=params.yaw_inertia_kgm2 * pm.yaw_inertia_scale,
            hub_inertia_kgm2=params.hub_inertia_kgm2 * pm.wheel_inertia_scale,
            motor_rotor_inertia_kgm2=params.motor_rotor_inertia_kgm2 * pm.wheel_inertia_scale,
            gear_efficiency=efficiency,
            viscous_nms=params.viscous_nms * pm.viscous_scale,
            coulomb_nm=params.coulomb_nm * pm.coulomb_scale,
            surfaces=surfaces,
            leg=leg,
        )

    def summary(self, seed: int, ins: InsErrors | None = None) -> dict[str, Any]:
        """The ``plant`` object of metrics.json. ``ins``: the effective INS errors when the run changed
        the profile's latency and RMS figures (``[emulator] ins_*``); default: the profile's. The
        correlation times are the profile's."""
        e = self.ins
        shown = e if ins is None else ins
        return {
            "profile": self.name,
            "source": self.source,
            "seed": int(seed),
            "ins_position_noise_m": shown.position_rms_m,
            "ins_velocity_noise_mps": shown.velocity_rms_mps,
            "ins_roll_pitch_noise_deg": math.degrees(shown.roll_pitch_rms_rad),
            "ins_heading_noise_deg": math.degrees(shown.heading_rms_rad),
            "ins_latency_s": shown.latency_s,
            "ins_position_correlation_s": e.position_correlation_s,
            "ins_velocity_correlation_s": e.velocity_correlation_s,
            "ins_heading_correlation_s": e.heading_correlation_s,
            "params": dataclasses.asdict(self.params),
            "tire": dataclasses.asdict(self.tire),
            "drive": dataclasses.asdict(self.drive),
            "cylinder": dataclasses.asdict(self.cylinder),
            "sim_io": self.sim.io,
        }


def shipped_profiles() -> list[str]:
    """Names of the shipped profiles."""
    return sorted(p.stem for p in PLANTS_DIR.glob("*.toml"))


def load_plant_profile(name_or_path: str | Path | None = None) -> PlantProfile:
    """A shipped profile by name ("ideal", "bitnaza") or a profile file (a path, or a name ending in
    ``.toml``); None: :data:`DEFAULT_PLANT_PROFILE`. Raises :class:`PlantProfileError`."""
    ref = DEFAULT_PLANT_PROFILE if name_or_path is None else name_or_path
    text = str(ref)
    is_path = isinstance(ref, Path) or text.endswith(".toml") or "/" in text or "\\" in text
    if is_path:
        path = Path(text)
    else:
        path = PLANTS_DIR / f"{text}.toml"
        if not path.is_file():
            raise PlantProfileError(
                f"unknown plant profile {text!r}; shipped: {shipped_profiles()} (or a .toml path)"
            )
    doc = read_toml(path, PlantProfileError)
    return PlantProfile.from_dict(doc, str(path), default_name=path.stem)
