"""Plant-parameter and sensor draws -> what the closed-loop sim can apply: the ONE place they are mapped.

A run's draws are a dict of dotted overrides, e.g. ``{"body.mass_kg": 283.1, "surface": "wet_asphalt",
"tire.surfaces.dry_asphalt.c1": 1.21}``. What the sim supports today:

- ``surface``: the plant's road surface (a ``[tire.surfaces.*]`` name of robot.toml; model mismatch);
- any leaf of robot.toml, by its dotted path (``body.*``, ``wheel.*``, ``tire.*``, ``leg.*``, in the
  file's units: ``leg.steer_max_deg`` is in deg): the plant gets these parameters, the controller keeps
  the nominal ones.

Anything else (sensor figures such as ``ins.position_noise_m``, plant profiles) is refused with a
PlantDrawError that says why: the current sim has perfect sensors and one plant model. Plant profiles
connect here: ``apply_plant_draws`` is the only function that turns draws into plant inputs.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil_gateway.model.params import RobotParams, RobotParamsError, robot_params_from_dict
from hil_gateway.resources import data_path

SURFACE_KEY = "surface"
"""Draw key of the plant's road surface (a string)."""


class PlantDrawError(ValueError):
    """A draw key or value the plant cannot take (unknown key, sensor figure, bad value)."""


@dataclass(frozen=True)
class PlantSetup:
    """What one run's draws give the sim: plant parameters and road surface (None: the controller's)."""

    params: RobotParams | None = None
    surface: str | None = None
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


def check_draw_key(key: str, robot_doc: Mapping[str, Any], profile: str | None = None) -> None:
    """Raise PlantDrawError unless ``apply_plant_draws`` can apply ``key`` (checked before a sweep starts)."""
    if profile is not None:
        raise PlantDrawError(
            f"plant profile {profile!r}: plant profiles are not available to the sweep yet; the sim's "
            "plant is robot.toml with the draws applied (leave plant_profile out)"
        )
    if key == SURFACE_KEY:
        return
    node: Any = robot_doc
    parts = key.split(".")
    for i, part in enumerate(parts):
        if not isinstance(node, Mapping) or part not in node:
            head = ".".join(parts[:i]) or "robot.toml"
            raise PlantDrawError(
                f"{key!r} is not a parameter the sim can apply: no {part!r} in {head} (the sim applies "
                f"'surface' and the robot.toml leaves body.*, wheel.*, tire.*, leg.*; sensor figures "
                f"such as ins.* need the plant profiles' sensor models, which the current sim has not: "
                f"its sensors are perfect)"
            )
        node = node[part]
    if isinstance(node, bool) or not isinstance(node, int | float):
        raise PlantDrawError(f"{key!r} is a table of robot.toml, not a number: name one of its keys")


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
    for key, value in draws.items():
        check_draw_key(key, doc, profile)
        if key == SURFACE_KEY:
            if not isinstance(value, str) or value not in surfaces_of(doc):
                raise PlantDrawError(f"surface {value!r} is not one of {surfaces_of(doc)}")
            surface = value
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise PlantDrawError(f"{key} must be a finite number, got {value!r}")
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
    return PlantSetup(params=params, surface=surface, applied=dict(draws))
