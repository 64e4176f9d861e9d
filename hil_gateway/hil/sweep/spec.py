"""Sweep files: what a campaign runs (scenarios, draws, controller-settings grid) and its expansion into runs.

A sweep file is TOML with four tables (schema and an example: README "Campaigns",
``hil_gateway/data/sweeps/example.toml``)::

    [sweep]     scenarios, samples, seed, mode ("sim" | "demo"), controller, solver, duration_s, robot,
                plant_profile, run_plots, worst_by, name
    [plant]     plant-parameter draws: dotted.key = {nominal, tolerance, distribution} | {choices} | value
    [sensors]   sensor-figure draws, same form (applied by hil.sweep.plant.apply_plant_draws)
    [settings]  controller-settings grid: ControllerConfig field = [v1, v2, ...]

Draws: ``uniform`` is U(nominal - tolerance, nominal + tolerance); ``normal`` is N(nominal, sigma^2) with
sigma = tolerance / 3 (the tolerance is the +-3 sigma band), clipped to that band; ``choices`` picks one
entry with equal probability; a plain value is fixed. Every run has a seed, a function of (sweep seed,
sample index) only, and each key is drawn from its own generator seeded by (run seed, key): the same
sample has the same plant in every scenario and every settings cell (a fair comparison), and adding a
key leaves the other keys' draws unchanged.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil_gateway.control.config import SOLVERS, ControllerConfig
from hil_gateway.errors import ConfigError
from hil_gateway.hil.sweep.plant import PlantDrawError, check_draw_key, read_robot_doc, surfaces_of
from hil_gateway.resources import data_path
from hil_gateway.tomlconf import read_toml
from hil_gateway.world.scenario import ScenarioError, load_scenario, scenario_path

MODES = ("sim", "demo")
DISTRIBUTIONS = ("normal", "uniform")
DRAW_TABLES = ("plant", "sensors")
SUMMARY_METRICS = (
    "max_abs_error_x_m",
    "max_abs_error_y_m",
    "max_abs_error_yaw_deg",
    "max_abs_error_lateral_m",
    "rms_error_lateral_m",
    "max_abs_slip",
    "solve_ms_median",
    "solve_ms_p99",
    "solve_ms_max",
)
"""Per-run metrics the summary gives p50 / p95 / max of; ``worst_by`` must be one of the errors."""
ERROR_METRICS = SUMMARY_METRICS[:5]
DEFAULT_SWEEP = "example"
"""The shipped sweep file used when no ``--config`` is given."""

_SWEEP_KEYS = {
    "name",
    "scenarios",
    "samples",
    "seed",
    "mode",
    "controller",
    "solver",
    "duration_s",
    "robot",
    "plant_profile",
    "run_plots",
    "worst_by",
}
_DRAW_SPEC_KEYS = {"nominal", "tolerance", "distribution", "choices"}
_SETTING_EXCLUDED = {"name"}


class SweepSpecError(ConfigError):
    """A sweep file or flag is malformed; the message names the file, the table and the key."""


@dataclass(frozen=True)
class Draw:
    """How one plant parameter or sensor figure is drawn for each run.

    Attributes:
        key: dotted override key (e.g. "body.mass_kg", "surface", "ins.position_noise_m").
        table: "plant" or "sensors" (where the sweep file lists it).
        kind: "normal", "uniform", "choice" or "fixed".
        nominal, tolerance: centre and +- band of normal / uniform draws, in the key's unit.
        choices: the entries of a "choice" draw.
        value: the value of a "fixed" draw.
    """

    key: str
    table: str
    kind: str
    nominal: float = math.nan
    tolerance: float = 0.0
    choices: tuple[Any, ...] = ()
    value: Any = None

    def sample(self, rng: np.random.Generator) -> Any:
        """One draw from ``rng`` (floats as plain Python floats)."""
        if self.kind == "fixed":
            return self.value
        if self.kind == "choice":
            return self.choices[int(rng.integers(len(self.choices)))]
        if self.kind == "uniform":
            return float(rng.uniform(self.nominal - self.tolerance, self.nominal + self.tolerance))
        x = rng.normal(self.nominal, self.tolerance / 3.0)
        return float(np.clip(x, self.nominal - self.tolerance, self.nominal + self.tolerance))

    def to_toml_value(self) -> Any:
        """The sweep-file form of this draw."""
        if self.kind == "fixed":
            return self.value
        if self.kind == "choice":
            return {"choices": list(self.choices)}
        return {"nominal": self.nominal, "tolerance": self.tolerance, "distribution": self.kind}


@dataclass(frozen=True, kw_only=True)
class RunSettings:
    """How every run of a sweep runs (the [sweep] keys of the module docstring that a run task carries)."""

    mode: str = "sim"
    controller: str | None = None
    solver: str = "rti"
    duration_s: float | None = None
    robot: str | None = None
    plant_profile: str | None = None

    def run_settings(self) -> dict[str, Any]:
        """These fields by name (mode, controller, solver, duration_s, robot, plant_profile)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(RunSettings)}


@dataclass(frozen=True)
class SweepSpec(RunSettings):
    """A parsed, validated sweep (see the module docstring for the meaning of each field).

    ``scenarios`` holds shipped names or absolute paths; ``robot`` an absolute path or None (shipped);
    ``settings`` maps ControllerConfig fields to the grid's values; ``source`` is where it came from.
    """

    scenarios: tuple[str, ...]
    samples: int = 8
    seed: int = 0
    run_plots: bool = False
    worst_by: str = "max_abs_error_lateral_m"
    name: str = "sweep"
    draws: tuple[Draw, ...] = ()
    settings: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    source: str = "<dict>"

    def to_dict(self) -> dict[str, Any]:
        """The sweep-file form (JSON-able; ``spec_from_dict`` reads it back to an equal spec)."""
        sweep: dict[str, Any] = {
            "name": self.name,
            "scenarios": list(self.scenarios),
            "samples": self.samples,
            "seed": self.seed,
            "mode": self.mode,
            "solver": self.solver,
            "run_plots": self.run_plots,
            "worst_by": self.worst_by,
        }
        for k in ("controller", "duration_s", "robot", "plant_profile"):
            if getattr(self, k) is not None:
                sweep[k] = getattr(self, k)
        doc: dict[str, Any] = {"sweep": sweep}
        for table in DRAW_TABLES:
            doc[table] = {d.key: d.to_toml_value() for d in self.draws if d.table == table}
        doc["settings"] = {k: [_toml_setting(v) for v in vals] for k, vals in self.settings}
        return doc

    def settings_grid(self) -> list[dict[str, Any]]:
        """Every combination of the settings grid (one empty dict when there is no grid)."""
        keys = [k for k, _ in self.settings]
        return [
            dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(v for _, v in self.settings))
        ]


@dataclass(frozen=True)
class RunTask(RunSettings):
    """One run of a sweep: everything a worker needs (picklable; no open resources).

    ``run_id`` ("<scenario>/<settings label>/<sample>") is the key of the run in runs.jsonl.
    ``scenario_doc`` and ``robot_doc`` are the parsed scenario and robot files, carried with the task
    so that a sim run on another machine (a Ray node) does not need the files there.
    """

    run_id: str
    scenario: str
    scenario_label: str
    sample: int
    seed: int
    settings: dict[str, Any]
    settings_label: str
    draws: dict[str, Any]
    plots: bool = False
    scenario_doc: dict[str, Any] | None = field(default=None, repr=False)
    robot_doc: dict[str, Any] | None = field(default=None, repr=False)

    def inputs(self) -> dict[str, Any]:
        """What determines the run's result (recorded in runs.jsonl; ``--resume`` checks it)."""
        return {
            "scenario": self.scenario,
            "settings": dict(self.settings),
            "draws": dict(self.draws),
            **self.run_settings(),
        }


# ---- seeds and draws ------------------------------------------------------------------------------


def run_seed(sweep_seed: int, sample: int) -> int:
    """The seed of sample ``sample`` of a sweep with seed ``sweep_seed`` (a 32-bit integer)."""
    return int(np.random.SeedSequence([sweep_seed, sample]).generate_state(1, dtype=np.uint32)[0])


def draw_values(draws: tuple[Draw, ...], seed: int) -> dict[str, Any]:
    """The draws of the run with seed ``seed``: each key from default_rng((seed, crc32(key)))."""
    return {d.key: d.sample(np.random.default_rng([seed, zlib.crc32(d.key.encode())])) for d in draws}


def settings_label(settings: Mapping[str, Any]) -> str:
    """``"r_u=0.5,q_pos=2"``; ``"default"`` when no setting is changed."""
    if not settings:
        return "default"
    return ",".join(f"{k}={_fmt(v)}" for k, v in settings.items())


def scenario_label(scenario: str) -> str:
    """The scenario's short name in run ids and tables (a shipped name, or a file's stem)."""
    return Path(scenario).stem


def expand_tasks(spec: SweepSpec) -> list[RunTask]:
    """Every run of the sweep, ordered scenario -> settings cell -> sample."""
    tasks = []
    robot_doc = read_robot_doc(spec.robot)
    for scen in spec.scenarios:
        label = scenario_label(scen)
        with open(scenario_path(scen), "rb") as f:
            scen_doc = tomllib.load(f)
        for combo in spec.settings_grid():
            slabel = settings_label(combo)
            for i in range(spec.samples):
                seed = run_seed(spec.seed, i)
                tasks.append(
                    RunTask(
                        run_id=f"{label}/{slabel}/{i:04d}",
                        scenario=scen,
                        scenario_label=label,
                        sample=i,
                        seed=seed,
                        settings=dict(combo),
                        settings_label=slabel,
                        draws=draw_values(spec.draws, seed),
                        **spec.run_settings(),
                        plots=spec.run_plots,
                        scenario_doc=scen_doc,
                        robot_doc=robot_doc,
                    )
                )
    return tasks


# ---- parsing ---------------------------------------------------------------------------------------


def sweep_file_path(name_or_path: str | Path) -> Path:
    """A shipped sweep name (``example``) or a file path."""
    p = Path(name_or_path)
    if p.suffix != ".toml" and p.parent == Path("."):
        return data_path("sweeps", f"{p.name}.toml")
    return p


def load_sweep_file(name_or_path: str | Path) -> SweepSpec:
    """Parse and validate a sweep file (a shipped name or a path); SweepSpecError on any problem."""
    p = sweep_file_path(name_or_path)
    doc = read_toml(p, SweepSpecError)
    return spec_from_dict(doc, src=str(p), base_dir=p.resolve().parent)


def spec_from_dict(doc: Mapping[str, Any], src: str = "<dict>", base_dir: Path | None = None) -> SweepSpec:
    """Validate a sweep document (the parsed file); relative paths are resolved against ``base_dir``."""
    unknown = sorted(set(doc) - {"sweep", *DRAW_TABLES, "settings"})
    if unknown:
        raise SweepSpecError(
            f"{src}: unknown table(s) {unknown}; known: [sweep], [plant], [sensors], [settings]"
        )
    sweep = doc.get("sweep")
    if not isinstance(sweep, Mapping):
        raise SweepSpecError(f"{src}: missing table [sweep]")
    bad = sorted(set(sweep) - _SWEEP_KEYS)
    if bad:
        raise SweepSpecError(f"{src}: unknown key(s) in [sweep]: {bad}; known: {sorted(_SWEEP_KEYS)}")

    def where(key: str) -> str:
        return f"{src}: [sweep] {key}"

    scen = sweep.get("scenarios")
    if isinstance(scen, str):
        scen = [scen]
    if not isinstance(scen, list) or not scen or not all(isinstance(s, str) and s for s in scen):
        raise SweepSpecError(f"{where('scenarios')}: must be a non-empty list of scenario names or files")
    scenarios = tuple(_resolve_scenario(s, base_dir, where("scenarios")) for s in scen)
    labels = [scenario_label(s) for s in scenarios]
    if len(set(labels)) != len(labels):
        raise SweepSpecError(f"{where('scenarios')}: two scenarios share a name: {labels}")

    samples = _int(sweep, "samples", 8, where, minimum=1)
    seed = _int(sweep, "seed", 0, where, minimum=0)
    mode = _choice(sweep, "mode", "sim", MODES, where)
    controller = sweep.get("controller")
    if controller is not None and controller not in ("no1", "no2"):
        raise SweepSpecError(f"{where('controller')}: must be 'no1' or 'no2', got {controller!r}")
    solver = _choice(sweep, "solver", "rti", SOLVERS, where)
    duration = sweep.get("duration_s")
    if duration is not None and (
        isinstance(duration, bool) or not isinstance(duration, int | float) or not duration > 0
    ):
        raise SweepSpecError(f"{where('duration_s')}: must be a number > 0 (s), got {duration!r}")
    robot = sweep.get("robot")
    if robot is not None:
        if not isinstance(robot, str):
            raise SweepSpecError(f"{where('robot')}: must be a file path")
        rp = Path(robot)
        robot = str(rp if rp.is_absolute() or base_dir is None else (base_dir / rp).resolve())
    profile = sweep.get("plant_profile")
    if profile is not None and not isinstance(profile, str):
        raise SweepSpecError(f"{where('plant_profile')}: must be a profile name")
    run_plots = sweep.get("run_plots", False)
    if not isinstance(run_plots, bool):
        raise SweepSpecError(f"{where('run_plots')}: must be true or false")
    worst_by = _choice(sweep, "worst_by", "max_abs_error_lateral_m", ERROR_METRICS, where)
    name = sweep.get("name", Path(src).stem if src.endswith(".toml") else "sweep")
    if not isinstance(name, str):
        raise SweepSpecError(f"{where('name')}: must be a string")

    try:
        robot_doc = read_robot_doc(robot)
    except PlantDrawError as e:
        raise SweepSpecError(f"{where('robot')}: {e}") from e
    draws: list[Draw] = []
    seen: dict[str, str] = {}
    for table in DRAW_TABLES:
        t = doc.get(table, {})
        if not isinstance(t, Mapping):
            raise SweepSpecError(f"{src}: [{table}] must be a table")
        for key, value in _flatten_draws(t):
            w = f"{src}: [{table}] {key}"
            if key in seen:
                raise SweepSpecError(f"{w}: also given in [{seen[key]}]")
            seen[key] = table
            d = _parse_draw(key, table, value, w)
            try:
                check_draw_key(key, robot_doc, profile)
            except PlantDrawError as e:
                raise SweepSpecError(f"{w}: {e}") from e
            if key == "surface":
                known = surfaces_of(robot_doc)
                vals = d.choices if d.kind == "choice" else (d.value,)
                for v in vals:
                    if v not in known:
                        raise SweepSpecError(f"{w}: unknown surface {v!r}; known: {known}")
            elif d.kind in ("choice", "fixed"):
                vals = d.choices if d.kind == "choice" else (d.value,)
                if any(isinstance(v, bool) or not isinstance(v, int | float) for v in vals):
                    raise SweepSpecError(f"{w}: values must be numbers")
            draws.append(d)
    if mode == "demo" and draws:
        raise SweepSpecError(
            f"{src}: [{draws[0].table}] {draws[0].key}: mode 'demo' cannot apply plant or sensor draws yet "
            "(the demo's plant is the shipped model); use mode 'sim' or remove the draws"
        )

    settings_t = doc.get("settings", {})
    if not isinstance(settings_t, Mapping):
        raise SweepSpecError(f"{src}: [settings] must be a table")
    settings: list[tuple[str, tuple[Any, ...]]] = []
    for key, value in settings_t.items():
        values = value if isinstance(value, list) else [value]
        w = f"{src}: [settings] {key}"
        if not values:
            raise SweepSpecError(f"{w}: give at least one value")
        conv = tuple(setting_value(key, v, w) for v in values)
        if len(set(map(repr, conv))) != len(conv):
            raise SweepSpecError(f"{w}: a value is repeated: {list(values)}")
        settings.append((key, conv))

    spec = SweepSpec(
        scenarios=scenarios,
        samples=samples,
        seed=seed,
        mode=mode,
        controller=controller,
        solver=solver,
        duration_s=float(duration) if duration is not None else None,
        robot=robot,
        plant_profile=profile,
        run_plots=run_plots,
        worst_by=worst_by,
        name=name,
        draws=tuple(draws),
        settings=tuple(settings),
        source=src,
    )
    _check_settings_combos(spec, src)
    return spec


def parse_set_arg(arg: str) -> tuple[str, list[Any]]:
    """``--set key=v1,v2,...`` -> (key, typed values); SweepSpecError naming the flag otherwise."""
    key, sep, vals = arg.partition("=")
    key = key.strip()
    w = f"--set {arg}"
    if not sep or not key or not vals.strip():
        raise SweepSpecError(f"{w}: expected KEY=V1,V2,... (e.g. r_u=0.5,1.0)")
    return key, [setting_value(key, _from_text(v.strip()), w) for v in vals.split(",")]


def override_spec(
    spec: SweepSpec,
    *,
    scenarios: list[str] | None = None,
    samples: int | None = None,
    seed: int | None = None,
    sets: list[str] | None = None,
    mode: str | None = None,
    controller: str | None = None,
    solver: str | None = None,
    duration_s: float | None = None,
) -> SweepSpec:
    """The spec with command-line flags applied (``--set`` replaces or adds a settings key)."""
    doc = spec.to_dict()
    sw = doc["sweep"]
    if scenarios:
        sw["scenarios"] = [str(Path(s).resolve()) if _is_file_ref(s) else s for s in scenarios]
    for k, v in (
        ("samples", samples),
        ("seed", seed),
        ("mode", mode),
        ("controller", controller),
        ("solver", solver),
        ("duration_s", duration_s),
    ):
        if v is not None:
            sw[k] = v
    for arg in sets or []:
        key, values = parse_set_arg(arg)
        doc["settings"][key] = [_toml_setting(v) for v in values]
    changed = bool(scenarios or sets) or any(
        v is not None for v in (samples, seed, mode, controller, solver, duration_s)
    )
    src = f"{spec.source} with the command-line flags" if changed else spec.source
    return spec_from_dict(doc, src=src, base_dir=None)


# ---- helpers ---------------------------------------------------------------------------------------


def _is_file_ref(s: str) -> bool:
    return s.endswith(".toml") or "/" in s or "\\" in s


def _resolve_scenario(s: str, base_dir: Path | None, where: str) -> str:
    if _is_file_ref(s):
        p = Path(s)
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        s = str(p.resolve())
    try:
        load_scenario(s)
    except ScenarioError as e:
        raise SweepSpecError(f"{where}: {e}") from e
    return s


def _int(t: Mapping[str, Any], key: str, default: int, where, minimum: int) -> int:
    v = t.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise SweepSpecError(f"{where(key)}: must be an integer >= {minimum}, got {v!r}")
    return int(v)


def _choice(t: Mapping[str, Any], key: str, default: str, allowed: tuple[str, ...], where) -> str:
    v = t.get(key, default)
    if v not in allowed:
        raise SweepSpecError(f"{where(key)}: must be one of {list(allowed)}, got {v!r}")
    return str(v)


def _flatten_draws(t: Mapping[str, Any], prefix: str = ""):
    """(dotted key, value) of a draw table; TOML's unquoted dotted keys arrive as nested tables."""
    for k, v in t.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and not (set(v) & _DRAW_SPEC_KEYS):
            yield from _flatten_draws(v, prefix=f"{key}.")
        else:
            yield key, v


def _parse_draw(key: str, table: str, value: Any, w: str) -> Draw:
    if isinstance(value, Mapping):
        bad = sorted(set(value) - _DRAW_SPEC_KEYS)
        if bad:
            raise SweepSpecError(
                f"{w}: unknown key(s) {bad}; a draw is {{ nominal, tolerance, distribution }}"
            )
        if "choices" in value:
            if set(value) != {"choices"}:
                raise SweepSpecError(f"{w}: 'choices' goes alone (no nominal / tolerance / distribution)")
            ch = value["choices"]
            if not isinstance(ch, list) or not ch:
                raise SweepSpecError(f"{w}: choices must be a non-empty list")
            return Draw(key, table, "choice", choices=tuple(ch))
        missing = sorted({"nominal", "tolerance", "distribution"} - set(value))
        if missing:
            raise SweepSpecError(f"{w}: missing {missing} (a draw is {{ nominal, tolerance, distribution }})")
        dist = value["distribution"]
        if dist not in DISTRIBUTIONS:
            raise SweepSpecError(f"{w}: distribution must be one of {list(DISTRIBUTIONS)}, got {dist!r}")
        nom, tol = value["nominal"], value["tolerance"]
        for n, v in (("nominal", nom), ("tolerance", tol)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise SweepSpecError(f"{w}: {n} must be a finite number, got {v!r}")
        if tol < 0:
            raise SweepSpecError(f"{w}: tolerance must be >= 0, got {tol!r}")
        return Draw(key, table, dist, nominal=float(nom), tolerance=float(tol))
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise SweepSpecError(f"{w}: must be a number, a string or a draw table, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise SweepSpecError(f"{w}: must be finite, got {value!r}")
    return Draw(key, table, "fixed", value=float(value) if isinstance(value, int) else value)


_FIELDS = {f.name: f for f in dataclasses.fields(ControllerConfig)}


def setting_value(key: str, value: Any, w: str) -> Any:
    """``value`` checked and converted for ControllerConfig field ``key`` (SweepSpecError naming ``w``)."""
    f = _FIELDS.get(key)
    if f is None or key in _SETTING_EXCLUDED:
        known = sorted(k for k in _FIELDS if k not in _SETTING_EXCLUDED)
        raise SweepSpecError(f"{w}: {key!r} is not a controller setting; known: {known}")
    typ = str(f.type).replace(" ", "")
    optional = typ.endswith("|None")
    base = typ.removesuffix("|None")
    if optional and (value is None or (isinstance(value, str) and value.lower() == "none")):
        return None
    ok = False
    if base == "bool":
        ok = isinstance(value, bool)
    elif base == "int":
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif base == "float":
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        value = float(value) if ok else value
    elif base == "str":
        ok = isinstance(value, str)
    if not ok:
        raise SweepSpecError(f"{w}: {key} takes {typ.replace('|', ' | ')} values, got {value!r}")
    return value


def _check_settings_combos(spec: SweepSpec, src: str) -> None:
    presets = {spec.controller} if spec.controller else {load_scenario(s).controller for s in spec.scenarios}
    for combo in spec.settings_grid():
        for preset in sorted(presets):
            try:
                ControllerConfig.preset(preset, **{"solver": spec.solver, **combo})
            except ValueError as e:
                raise SweepSpecError(
                    f"{src}: [settings] {settings_label(combo)}: invalid for controller {preset}: {e}"
                ) from e


def _from_text(s: str) -> Any:
    """A --set value as TOML would read it: int, float, true/false, else the string."""
    if s.lower() in ("true", "false"):
        return s.lower() == "true"
    for conv in (int, float):
        try:
            return conv(s)
        except ValueError:
            pass
    return s


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _toml_setting(v: Any) -> Any:
    return "none" if v is None else v


__all__ = [
    "Draw",
    "RunTask",
    "SweepSpec",
    "SweepSpecError",
    "draw_values",
    "expand_tasks",
    "load_sweep_file",
    "override_spec",
    "parse_set_arg",
    "run_seed",
    "settings_label",
    "spec_from_dict",
]
