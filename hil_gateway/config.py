"""gateway.toml as one typed object: :class:`GatewayConfig`, read once by :func:`load_gateway_config`.

Tables: ``[can]`` -> CanConfig (required), ``[service]`` + ``[zenoh]`` -> ServiceConfig, ``[rt]`` ->
RtConfig. Every bad value raises a :class:`~hil_gateway.errors.ConfigError` naming the file, the table and
the key. Other tables (``[emulator]``, read by ``plant-emulator``) are left alone.
Layering: imports can, service (its config) and rt; used by the commands and ``hil_gateway.preflight``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil_gateway.can.config import CanConfig, can_config_from_doc
from hil_gateway.errors import ConfigError
from hil_gateway.resources import data_path
from hil_gateway.rt import RtConfig, rt_config_from_dict
from hil_gateway.service.config import ServiceConfig, service_config_from_dict
from hil_gateway.tomlconf import read_toml

GATEWAY_TABLES = ("can", "service", "zenoh", "rt")
"""The tables of gateway.toml the gateway reads."""


@dataclass(frozen=True)
class GatewayConfig:
    """Everything the gateway reads from gateway.toml.

    Attributes:
        can: the ``[can]`` table (buses, node ids, scaling, control period).
        service: ``[service]`` and ``[zenoh]`` (scenario, clock, timeouts, zenoh config file).
        rt: the ``[rt]`` real-time knobs.
        path: the file read (None: built in code); relative paths in it are relative to its folder.
    """

    can: CanConfig = field(default_factory=CanConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)
    rt: RtConfig = field(default_factory=RtConfig)
    path: Path | None = None

    @property
    def scenario(self) -> str:
        """``[service] scenario``: a shipped scenario name or a file."""
        return self.service.scenario

    def zenoh_config_path(self) -> Path:
        """The zenoh config file to open (``[zenoh] config``, relative to this file's folder)."""
        return self.service.zenoh_config_path(self.path.parent if self.path is not None else None)


def gateway_config_parts(doc: dict[str, Any], file: str | Path | None = None) -> dict[str, Any]:
    """Each part of a parsed gateway.toml built on its own: name ("can", "service", "rt") -> the config
    object, or the ConfigError building it raised (``hil-gateway check`` reports every one)."""
    builders = {
        "can": lambda: can_config_from_doc(doc, file),
        "service": lambda: service_config_from_dict(doc.get("service"), doc.get("zenoh"), file),
        "rt": lambda: rt_config_from_dict(doc.get("rt"), file),
    }
    parts: dict[str, Any] = {}
    for name, build in builders.items():
        try:
            parts[name] = build()
        except ConfigError as exc:
            parts[name] = exc
    return parts


def gateway_config_from_dict(doc: dict[str, Any], file: str | Path | None = None) -> GatewayConfig:
    """GatewayConfig from a parsed gateway.toml; raises the first part's ConfigError."""
    parts = gateway_config_parts(doc, file)
    for part in parts.values():
        if isinstance(part, ConfigError):
            raise part
    return GatewayConfig(**parts, path=Path(file) if file is not None else None)


def load_gateway_config(path: str | Path | None = None) -> GatewayConfig:
    """Read gateway.toml once (default: the shipped one) and build every part; ConfigError on a bad value."""
    p = Path(path) if path is not None else data_path("gateway.toml")
    return gateway_config_from_dict(read_toml(p), p)
