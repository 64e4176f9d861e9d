"""Zenoh side of the gateway: session from the user's config, obstacle / liveliness / command inboxes, status.

Key expressions (docs/perception.md, docs/service.md):
    bitnaza/perception/obstacles        perception -> gateway, JSON schema v1 obstacle events
    bitnaza/perception/alive/<node>     liveliness token of each perception node
    bitnaza/gateway/status              gateway -> dashboards, JSON status once per status period
    bitnaza/gateway/command             anyone -> gateway, JSON {"command": "resume" | "stop"}
    bitnaza/gateway/alive               liveliness token of the gateway

Zenoh calls the callbacks below on its own threads; they only put into ``Inbox`` objects.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from hil_gateway.errors import ConfigError
from hil_gateway.perception.obstacles import Inbox
from hil_gateway.perception.schema import ObstacleRejected, decode_json_text
from hil_gateway.resources import data_path

KEY_OBSTACLES = "bitnaza/perception/obstacles"
KEY_PERCEPTION_ALIVE = "bitnaza/perception/alive"
KEY_STATUS = "bitnaza/gateway/status"
KEY_COMMAND = "bitnaza/gateway/command"
KEY_GATEWAY_ALIVE = "bitnaza/gateway/alive"

COMMANDS = ("resume", "stop")
MAX_COMMAND_BYTES = 1024  # a command is one short JSON object; larger payloads are refused unparsed


class ZenohConfigError(ConfigError):
    """The zenoh configuration file cannot be used."""


def default_config_path() -> Path:
    """The shipped default: a peer on tcp/127.0.0.1:7447, multicast scouting off."""
    return data_path("zenoh-peer.json5")


def load_config(
    path: str | Path | None = None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
) -> zenoh.Config:
    """Read the user's zenoh config file (default: the shipped one), optionally overriding endpoints.

    Multicast scouting is always forced off (the gateway never sends to addresses it was not given).
    """
    path = Path(path) if path is not None else default_config_path()
    if not path.is_file():
        raise ZenohConfigError("zenoh config file does not exist", file=path)
    try:
        conf = zenoh.Config.from_file(str(path))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if listen is not None:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if connect is not None:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
    except Exception as exc:  # zenoh raises ZError with the parser's message
        raise ZenohConfigError(f"not a usable zenoh config: {exc}", file=path) from exc
    return conf


def parse_command(payload: object) -> str:
    """Validate a command message; returns the command name or raises ValueError.

    Total: the payload is size-capped (MAX_COMMAND_BYTES) before it is parsed, and every malformed
    input (wrong type, invalid UTF-8, not JSON, deep nesting, huge numbers) ends in ValueError.
    """
    try:
        obj = json.loads(decode_json_text(payload, MAX_COMMAND_BYTES))
    except ObstacleRejected as exc:
        raise ValueError(f"command payload: {exc}") from None
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"command is not JSON: {str(exc)[:200]}") from None
    cmd = obj.get("command") if isinstance(obj, dict) else None
    if not isinstance(cmd, str) or cmd not in COMMANDS:
        raise ValueError(f"command must be one of {COMMANDS}, got {str(cmd)[:40]!r}")
    return cmd


@dataclass
class GatewayZenoh:
    """The gateway's zenoh endpoints. Open with ``open``; ``close`` undeclares everything.

    Attributes:
        obstacles: raw obstacle payloads (validated by the control loop).
        liveliness: (token key, alive) changes of perception nodes.
        commands: raw command payloads.
    """

    session: zenoh.Session
    obstacles: Inbox[bytes] = field(default_factory=Inbox)
    liveliness: Inbox[tuple[str, bool]] = field(default_factory=Inbox)
    commands: Inbox[bytes] = field(default_factory=Inbox)
    _decls: list = field(default_factory=list)
    _status_pub: zenoh.Publisher | None = None

    @classmethod
    def open(cls, config: zenoh.Config) -> GatewayZenoh:
        self = cls(zenoh.open(config))
        s = self.session
        self._decls.append(
            s.declare_subscriber(KEY_OBSTACLES, lambda sample: self.obstacles.put(sample.payload.to_bytes()))
        )
        self._decls.append(
            s.declare_subscriber(KEY_COMMAND, lambda sample: self.commands.put(sample.payload.to_bytes()))
        )
        self._decls.append(
            s.liveliness().declare_subscriber(
                KEY_PERCEPTION_ALIVE + "/**",
                lambda sample: self.liveliness.put(
                    (str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
                ),
                history=True,
            )
        )
        self._decls.append(s.liveliness().declare_token(KEY_GATEWAY_ALIVE))
        self._status_pub = s.declare_publisher(KEY_STATUS)
        return self

    def publish_status(self, status: dict) -> None:
        """Publish one status message (JSON); never raises into the control loop."""
        try:
            if self._status_pub is not None:
                self._status_pub.put(json.dumps(status, separators=(",", ":")))
        except Exception:  # noqa: BLE001 - a dashboard problem must not stop the robot
            pass

    def close(self) -> None:
        for d in reversed(self._decls):
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._decls.clear()
        if self._status_pub is not None:
            self._status_pub.undeclare()
            self._status_pub = None
        self.session.close()
