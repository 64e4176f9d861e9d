"""The project's error classes: :class:`HilError` is the base of every error raised on purpose.

:class:`ConfigError` (also a ValueError) is a bad configuration or data file; it says where::

    gateway.toml: [can.buses.drive] bitrate: must be an integer 10000..8000000, got 0

Each loader has its own subclass (``RobotParamsError``, ``ScenarioError``, ``CanConfigError``, ...), so
existing ``except`` clauses keep catching what they caught. This module imports nothing from the project.
"""

from __future__ import annotations

import os
from typing import Any, Self


class HilError(Exception):
    """Base of every error the project raises on purpose."""


class ConfigError(HilError, ValueError):
    """A configuration or data file (or its dataclass) holds something unusable.

    Attributes:
        message: what is wrong (without the location).
        file: the file read, or None (built from a dict or in code).
        table: dotted TOML table, e.g. "can.buses.drive" ("" / None: the top level).
        key: the key inside the table, or None when the problem is the table as a whole.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | os.PathLike[str] | None = None,
        table: str | None = None,
        key: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.file = None if file is None else os.fspath(file)
        self.table = table or None
        self.key = key or None

    def __str__(self) -> str:
        where = f"{self.file}: " if self.file else ""
        if self.table:
            where += f"[{self.table}] "
        if self.key:
            where += f"{self.key}: "
        return where + self.message

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.message,), dict(self.__dict__))

    def in_file(self, file: str | os.PathLike[str] | None) -> Self:
        """Name ``file`` as the place of this error unless one is named already; returns self."""
        if self.file is None and file is not None:
            self.file = os.fspath(file)
        return self
