"""Plant-parameter and sensor draws -> what the closed-loop sim can apply: the ONE place they are mapped.

A run's draws are a dict of dotted overrides, e.g. ``{"body.mass_kg": 283.1, "surface": "wet_asphalt",
"ins.position_rms_m": 0.02}``:

- ``surface``: the plant's road surface (a ``[tire.surfaces.*]`` name of robot.toml; model mismatch);
- any leaf of robot.toml, by its dotted path (``body.*``, ``wheel.*``, ``tire.*``, ``leg.*``, in the
  file's units: ``leg.steer_max_deg`` is in deg): the plant's base parameters (the controller keeps the
  nominal ones);
- any key of a plant profile (``plant_emulator/data/plants/*.toml``: ``params.*``, ``tire.*_scale``,
  ``drive.*``, ``encoder.*``, ``cylinder.*``, ``ins.*`` sensor figures, in the profile's units): an
  override of the sweep's plant profile (``plant_profile``, default ``DEFAULT_PLANT_PROFILE``), applied
  with ``PlantProfile.with_overrides``. A key that is both (``tire.c1_scale`` is a profile key,
  ``tire.surfaces.*`` robot.toml's) goes where it exists.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil_gateway.errors import HilError
from hil_gateway.model.params import RobotParams, RobotParamsError, robot_params_from_dict
from hil_gateway.resources import data_path
from plant_emulator.profile import PlantProfile, PlantProfileError, load_plant_profile

SURFACE_KEY = "surface"
"""Draw key of the plant's road surface (a string)."""


class PlantDrawError(HilError, ValueError):
    """A draw key or value the plant cannot take (unknown key, sensor figure, bad value)."""


@dataclass(frozen=True)
class PlantSetup:
    """What one run's draws give the sim: plant parameters and road surface (None: the controller's) and
    the plant profile with its overrides (its imperfections and sensor models)."""

    params: RobotParams | None = None
    surface: str | None = None
    profile: PlantProfile | None = None
    applied: dict[str, Any] = field(default_factory=dict)


def read_robot_doc(path: str | Path | None = None) -> dict[str, Any]:
    """The parsed robot parameter file (default: the shipped robot.toml) as a dict, for the draws."""
    p = Path(path) if path is not None else data_path("robot.toml")
    try:
        with open(p, "rb") as f:
            return tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise PlantDrawError(f"{p}: cannot read the robot parameters: {e}") from e


def surfaces_of(robot_doc: Mapping[str, Any]) -> list[str]:
    """Names of the road surfaces the robot file defines."""
    return sorted(robot_doc.get("tire", {}).get("surfaces", {}))


def _in_robot_doc(key: str, robot_doc: Mapping[str, Any]) -> bool:
    node: Any = robot_doc
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return False
        node = node[part]
    if isinstance(node, bool) or not isinstance(node, int | float):
        raise PlantDrawError(f"{key!r} is a table of robot.toml, not a number: name one of its keys")
    return True


def _profile_accepts(key: str, profile: PlantProfile) -> bool:
    try:
        profile.with_overrides({key: _current(profile, key)})
    except PlantProfileError:
        return False
    return True


def _current(profile: PlantProfile, key: str) -> Any:
    table, _, leaf = key.partition(".")
    return profile.raw.get(table, {}).get(leaf, 1.0)


def check_draw_key(key: str, robot_doc: Mapping[str, Any], profile: str | None = None) -> None:
    """Raise PlantDrawError unless ``apply_plant_draws`` can apply ``key`` (checked before a sweep starts)."""
    if key == SURFACE_KEY or _in_robot_doc(key, robot_doc):
        return
    prof = _load_profile(profile)
    if not _profile_accepts(key, prof):
        raise PlantDrawError(
            f"{key!r} is neither 'surface', a robot.toml leaf (body.*, wheel.*, tire.*, leg.*: "
            f"{_missing_part(key, robot_doc)}) nor a key of the plant profile {prof.name!r} (params.*, "
            f"tire.*_scale, drive.*, encoder.*, cylinder.*, ins.*: see docs/plant-emulator.md)"
        )


def _missing_part(key: str, robot_doc: Mapping[str, Any]) -> str:
    """Where the dotted ``key`` leaves robot.toml, e.g. "no 'mas_kg' in body"."""
    node: Any = robot_doc
    parts = key.split(".")
    for i, part in enumerate(parts):
        if not isinstance(node, Mapping) or part not in node:
            return f"no {part!r} in {'.'.join(parts[:i]) or 'robot.toml'}"
        node = node[part]
    return "not a number"


def _load_profile(profile: str | None) -> PlantProfile:
    try:
        return load_plant_profile(profile)
    except PlantProfileError as e:
        raise PlantDrawError(str(e)) from e


def apply_plant_draws(
    draws: Mapping[str, Any], robot_doc: Mapping[str, Any], profile: str | None = None
) -> PlantSetup:
    """Turn one run's draws into the sim's plant inputs (see the module docstring for the keys).

    ``robot_doc`` is the controller's robot parameter document (``read_robot_doc``); the plant's
    parameters are that document with the numeric draws written in, validated like a robot.toml.
    Raises PlantDrawError for a key it cannot apply or a value the plant cannot take.
    """
    doc = copy.deepcopy(dict(robot_doc))
    surface: str | None = None
    numeric = False
    overrides: dict[str, Any] = {}
    for key, value in draws.items():
        check_draw_key(key, doc, profile)
        if key == SURFACE_KEY:
            if not isinstance(value, str) or value not in surfaces_of(doc):
                raise PlantDrawError(f"surface {value!r} is not one of {surfaces_of(doc)}")
            surface = value
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise PlantDrawError(f"{key} must be a finite number, got {value!r}")
        if not _in_robot_doc(key, doc):
            overrides[key] = float(value)
            continue
        *tables, leaf = key.split(".")
        node = doc
        for t in tables:
            node = node[t]
        node[leaf] = float(value)
        numeric = True
    params = None
    if numeric:
        try:
            params = robot_params_from_dict(doc, src="plant draws")
        except RobotParamsError as e:
            raise PlantDrawError(str(e)) from e
    prof = _load_profile(profile)
    if overrides:
        try:
            prof = prof.with_overrides(overrides)
        except PlantProfileError as e:
            raise PlantDrawError(str(e)) from e
    return PlantSetup(params=params, surface=surface, profile=prof, applied=dict(draws))
