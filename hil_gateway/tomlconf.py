"""Reading TOML configuration: one file reader and a typed table reader.

Every problem raises a :class:`~hil_gateway.errors.ConfigError` (or the loader's subclass of it) naming the
file, the dotted table and the key::

    doc = Table(read_toml(path, RobotParamsError), file=path, error=RobotParamsError)
    body = doc.table("body", required=True)
    body.check_keys({"mass_kg", "length_m"})
    mass_kg = body.number("mass_kg", gt=0.0)          # required: no default
    cfg = doc.table("drives").build(DrivesConfig)     # a dataclass from a table, unknown keys refused

:class:`Checks` holds the value checks alone, for dataclasses that validate themselves in ``__post_init__``.
This module imports nothing from the project except ``errors`` (model, world, can and plant_emulator use it).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Iterable, Sequence
from typing import Any, Final, TypeVar

from hil_gateway.errors import ConfigError

T = TypeVar("T")
PathLike = str | os.PathLike[str]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Final[Any] = _Required()
"""Default of a key that must be present."""


def read_toml(path: PathLike, error: type[ConfigError] = ConfigError) -> dict[str, Any]:
    """Parse a TOML file; a missing or unreadable file or bad TOML raises ``error`` naming the file."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise error("cannot read: file not found", file=path) from exc
    except OSError as exc:  # a folder, no permission, ...
        raise error(f"cannot read: {exc.strerror or exc}", file=path) from exc
    except tomllib.TOMLDecodeError as exc:
        raise error(f"not valid TOML: {exc}", file=path) from exc


def is_number(value: Any) -> bool:
    """An int or a float, not a bool (TOML true is not 1)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def _fmt(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _interval(gt: float | None, ge: float | None, lt: float | None, le: float | None) -> str:
    """The bounds as text: "> 0", ">= 0", "in (0, 0.001]", "" (no bounds)."""
    lo = f"({_fmt(gt)}" if gt is not None else f"[{_fmt(ge)}" if ge is not None else ""
    hi = f"{_fmt(lt)})" if lt is not None else f"{_fmt(le)}]" if le is not None else ""
    if lo and hi:
        return f"in {lo}, {hi}"
    if lo:
        return (">" if gt is not None else ">=") + " " + lo[1:]
    if hi:
        return ("<" if lt is not None else "<=") + " " + hi[:-1]
    return ""


def _inside(v: float, gt: float | None, ge: float | None, lt: float | None, le: float | None) -> bool:
    return (
        (gt is None or v > gt)
        and (ge is None or v >= ge)
        and (lt is None or v < lt)
        and (le is None or v <= le)
    )


def _noted(message: str, note: str) -> str:
    return f"{message} ({note})" if note else message


class Checks:
    """Value checks for the keys of one table: each returns the value or raises ``error`` naming the key.

    Attributes: name (dotted table name, "" for the top level), file (or None), error (a ConfigError class).
    """

    def __init__(
        self, name: str = "", *, file: PathLike | None = None, error: type[ConfigError] = ConfigError
    ):
        self.name = name
        self.file = file
        self.error = error

    def fail(self, key: str | None, message: str) -> ConfigError:
        """The error to raise for ``key`` of this table (None: the table as a whole)."""
        return self.error(message, file=self.file, table=self.name, key=key)

    def check_number(
        self,
        key: str,
        value: Any,
        *,
        gt: float | None = None,
        ge: float | None = None,
        lt: float | None = None,
        le: float | None = None,
        finite: bool = True,
        note: str = "",
    ) -> float:
        """A number (not NaN; finite unless ``finite=False``) within the bounds, as a float."""
        bounds = _interval(gt, ge, lt, le)
        if not is_number(value) or math.isnan(value) or (finite and not math.isfinite(value)):
            kind = "a finite number" if finite else "a number"
            raise self.fail(
                key, _noted(f"must be {kind}{' ' + bounds if bounds else ''}, got {value!r}", note)
            )
        if not _inside(value, gt, ge, lt, le):
            raise self.fail(key, _noted(f"must be {bounds}, got {value!r}", note))
        return float(value)

    def check_integer(
        self, key: str, value: Any, *, ge: int | None = None, le: int | None = None, note: str = ""
    ) -> int:
        """An integer (not a bool) in [ge, le]."""
        if ge is not None and le is not None:
            bounds = f" {ge}..{le}"
        else:
            bounds = f" >= {ge}" if ge is not None else f" <= {le}" if le is not None else ""
        if isinstance(value, bool) or not isinstance(value, int) or not _inside(value, None, ge, None, le):
            raise self.fail(key, _noted(f"must be an integer{bounds}, got {value!r}", note))
        return value

    def check_flag(self, key: str, value: Any) -> bool:
        """true or false."""
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r}")
        return value

    def check_text(self, key: str, value: Any, *, nonempty: bool = False) -> str:
        """A string (non-empty if asked)."""
        if not isinstance(value, str) or (nonempty and not value):
            raise self.fail(key, f"must be a {'non-empty ' if nonempty else ''}string, got {value!r}")
        return value

    def check_list(self, key: str, value: Any) -> list[Any]:
        """A list (of anything; a tuple is taken too)."""
        if not isinstance(value, list | tuple):
            raise self.fail(key, f"expected a list, got {value!r}")
        return list(value)

    def check_choice(self, key: str, value: Any, choices: Sequence[str]) -> str:
        """One of ``choices``."""
        if not isinstance(value, str) or value not in choices:
            raise self.fail(key, f"must be one of {', '.join(map(repr, choices))}; got {value!r}")
        return value


class Table(Checks):
    """One TOML table being read: typed getters with defaults and bounds, sub-tables, unknown-key checks.

    A getter without a default makes the key required. ``raw`` is the table's dict.
    """

    def __init__(
        self,
        raw: Any,
        name: str = "",
        *,
        file: PathLike | None = None,
        error: type[ConfigError] = ConfigError,
    ):
        super().__init__(name, file=file, error=error)
        if not isinstance(raw, dict):
            raise self.fail(None, f"expected a table, got {raw!r}")
        self.raw: dict[str, Any] = raw

    def __contains__(self, key: str) -> bool:
        return key in self.raw

    def get(self, key: str, default: Any = None) -> Any:
        """The raw value (no check)."""
        return self.raw.get(key, default)

    def check_keys(self, allowed: Iterable[str], what: str = "key") -> None:
        """Raise for keys not in ``allowed`` (``what``: "key" or "table", for the message)."""
        allowed = set(allowed)
        unknown = sorted(k for k in self.raw if k not in allowed)
        if not unknown:
            return
        known = ", ".join(sorted(allowed))
        if len(unknown) == 1:
            raise self.fail(unknown[0], f"unknown {what} (allowed: {known})")
        raise self.fail(None, f"unknown {what}s {', '.join(unknown)} (allowed: {known})")

    def _present(self, key: str, default: Any) -> bool:
        if key in self.raw:
            return True
        if default is REQUIRED:
            raise self.fail(key, "required key is missing")
        return False

    def number(self, key: str, default: Any = REQUIRED, **bounds: Any) -> float:
        """A float (bounds as :meth:`Checks.check_number`); the default is returned as given, as a float."""
        if not self._present(key, default):
            return float(default)
        return self.check_number(key, self.raw[key], **bounds)

    def integer(self, key: str, default: Any = REQUIRED, **bounds: Any) -> int:
        """An integer (bounds as :meth:`Checks.check_integer`)."""
        return self.check_integer(key, self.raw[key], **bounds) if self._present(key, default) else default

    def text(self, key: str, default: Any = REQUIRED, *, nonempty: bool = False) -> str:
        """A string."""
        return (
            self.check_text(key, self.raw[key], nonempty=nonempty) if self._present(key, default) else default
        )

    def choice(self, key: str, choices: Sequence[str], default: Any = REQUIRED) -> str:
        """One of ``choices``."""
        return self.check_choice(key, self.raw[key], choices) if self._present(key, default) else default

    def flag(self, key: str, default: Any = REQUIRED) -> bool:
        """true or false."""
        return self.check_flag(key, self.raw[key]) if self._present(key, default) else default

    def array(self, key: str, default: Any = REQUIRED) -> list[Any]:
        """A list (of anything)."""
        return self.check_list(key, self.raw[key]) if self._present(key, default) else default

    def child_name(self, key: str) -> str:
        """Dotted name of the sub-table ``key``."""
        return f"{self.name}.{key}" if self.name else key

    def table(self, key: str, *, required: bool = False) -> Table:
        """The sub-table ``key`` (missing: an empty one, or an error when ``required``)."""
        if key not in self.raw:
            if required:
                raise self.error("table is missing", file=self.file, table=self.child_name(key))
            return Table({}, self.child_name(key), file=self.file, error=self.error)
        value = self.raw[key]
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, got {value!r}")
        return Table(value, self.child_name(key), file=self.file, error=self.error)

    def tables(self, key: str) -> list[Table]:
        """The array of tables ``[[key]]`` (missing: empty); element i is named "key #i+1"."""
        value = self.raw.get(key, [])
        if not isinstance(value, list):
            raise self.fail(key, f"expected an array of tables [[{key}]], got {value!r}")
        out = []
        for i, item in enumerate(value):
            name = f"{self.child_name(key)} #{i + 1}"
            if not isinstance(item, dict):
                raise self.error(f"expected a table, got {item!r}", file=self.file, table=name)
            out.append(Table(item, name, file=self.file, error=self.error))
        return out

    def make(self, cls: type[T], values: dict[str, Any]) -> T:
        """``cls(**values)``: a ConfigError it raises gets this file; a TypeError or other ValueError
        (a wrong shape, a plain dataclass check) becomes this table's error."""
        try:
            return cls(**values)
        except ConfigError as exc:
            exc.in_file(self.file)
            raise
        except (TypeError, ValueError) as exc:
            raise self.fail(None, str(exc)) from exc

    def build(self, cls: type[T], **values: Any) -> T:
        """The dataclass ``cls`` from this table's keys (each must be a field), ``values`` replacing some."""
        self.check_keys(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]
        return self.make(cls, {**self.raw, **values})
