"""Every exception class the project defines derives from HilError; configuration errors from ConfigError."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import hil_gateway
import plant_emulator
from hil_gateway.errors import ConfigError, HilError

# loader errors: a bad file or table; ``except ValueError`` and ``except <name>`` keep working
CONFIG_ERRORS = {
    "CanConfigError",
    "EmulatorConfigError",
    "RobotParamsError",
    "RtConfigError",
    "ScenarioError",
    "ServiceConfigError",
    "ZenohConfigError",
}


def _project_exception_classes() -> dict[str, type[BaseException]]:
    found: dict[str, type[BaseException]] = {}
    for package in (hil_gateway, plant_emulator):
        names = [package.__name__]
        names += [m.name for m in pkgutil.walk_packages(package.__path__, package.__name__ + ".")]
        for name in names:
            module = importlib.import_module(name)
            for _, cls in inspect.getmembers(module, inspect.isclass):
                if issubclass(cls, BaseException) and cls.__module__ == module.__name__:
                    found[f"{cls.__module__}.{cls.__qualname__}"] = cls
    return found


def test_every_project_error_is_a_hil_error():
    classes = _project_exception_classes()
    # the walk sees the known ones (a broken walk would pass vacuously)
    assert {c.__name__ for c in classes.values()} >= CONFIG_ERRORS | {
        "HilError",
        "LegKinematicsError",
        "ObstacleLogError",
        "ObstacleRejected",
        "RtError",
        "TraceError",
    }
    outside = sorted(name for name, cls in classes.items() if not issubclass(cls, HilError))
    assert outside == []


def test_config_errors_are_config_errors_and_value_errors():
    classes = {c.__name__: c for c in _project_exception_classes().values()}
    for name in CONFIG_ERRORS:
        assert issubclass(classes[name], ConfigError) and issubclass(classes[name], ValueError), name
    assert issubclass(classes["RtError"], RuntimeError)
    for name in ("LegKinematicsError", "ObstacleLogError", "ObstacleRejected"):
        assert issubclass(classes[name], ValueError), name
