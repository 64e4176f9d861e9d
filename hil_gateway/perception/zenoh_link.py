"""Zenoh side of the gateway: session from the user's config, obstacle / liveliness / command inboxes, status.

Key expressions (docs/perception.md, docs/service.md):
    bitnaza/perception/obstacles        perception -> gateway, JSON schema v1 obstacle events
    bitnaza/perception/alive/<node>     liveliness token of each perception node
    bitnaza/gateway/status              gateway -> dashboards, JSON status once per status period
    bitnaza/gateway/command             anyone -> gateway, JSON {"command": "resume" | "stop"}
    bitnaza/gateway/alive               liveliness token of the gateway
    [prefix/]bitnaza/odom, [prefix/]bitnaza/obstacles, [prefix/]diagnostics
                                        gateway -> ROS 2 through zenoh-bridge-ros2dds: CDR nav_msgs/Odometry,
                                        visualization_msgs/MarkerArray, diagnostic_msgs/DiagnosticArray
                                        (perception.ros2_topics; ``[zenoh] ros2``)

Zenoh calls the callbacks below on its own threads; they only put into inboxes, after a size check on
the payload (larger ones are counted and never copied). Every sample is labelled with who sent it
(``sender_of``): the ``sender`` its publisher put in the sample's attachment (``{"sender": "NAME"}`` or
plain ``NAME``) and, when the publisher set source info, its zenoh session id. The label is what the
publisher claims; who may publish at all is the zenoh router's access control (README, "Security model
of the command path").
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from hil_gateway.errors import ConfigError
from hil_gateway.perception.obstacles import FairInbox, Inbox
from hil_gateway.perception.ros2_topics import TOPICS, Ros2Config
from hil_gateway.perception.schema import MAX_PAYLOAD_BYTES, ObstacleRejected, decode_json_text
from hil_gateway.resources import data_path

KEY_OBSTACLES = "bitnaza/perception/obstacles"
KEY_PERCEPTION_ALIVE = "bitnaza/perception/alive"
KEY_STATUS = "bitnaza/gateway/status"
KEY_COMMAND = "bitnaza/gateway/command"
KEY_GATEWAY_ALIVE = "bitnaza/gateway/alive"

COMMANDS = ("resume", "stop")
MAX_COMMAND_BYTES = 1024  # a command is one short JSON object; larger payloads are refused unparsed
MAX_ATTACHMENT_BYTES = 256  # a sender label; longer attachments are not read
_SENDER_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._@:/-]{0,63}")
ANONYMOUS = "anonymous"


@dataclass(frozen=True)
class Received:
    """A payload as it arrived, with the sender label (``sender_of``)."""

    payload: bytes
    sender: str = ANONYMOUS


def sender_label(attachment: bytes | None, zid: str | None = None) -> str:
    """The sender label of a sample: its attachment's ``sender`` (JSON ``{"sender": NAME}`` or the plain
    text NAME, 1-64 characters of ``[A-Za-z0-9._@:/-]``; otherwise ``anonymous``), plus ``@`` and the
    first 8 hex digits of the publisher's zenoh id when known. Total: never raises."""
    name = ANONYMOUS
    if attachment is not None and 0 < len(attachment) <= MAX_ATTACHMENT_BYTES:
        try:
            text = attachment.decode("utf-8").strip()
            if text.startswith("{"):
                obj = json.loads(text)
                text = obj.get("sender", "") if isinstance(obj, dict) else ""
            if isinstance(text, str) and _SENDER_RE.fullmatch(text):
                name = text
        except (ValueError, RecursionError):
            pass
    if zid:
        name = f"{name}@{zid[:8]}"
    return name


def sender_of(sample: Any) -> str:
    """``sender_label`` of a zenoh sample (attachment; source info's zenoh id when the publisher set it)."""
    try:
        att = sample.attachment
        raw = att.to_bytes() if att is not None and len(att) <= MAX_ATTACHMENT_BYTES else None
        info = sample.source_info
        zid = str(info.source_id.zid) if info is not None else None
    except Exception:  # noqa: BLE001 - a label must never cost the sample
        raw, zid = None, None
    return sender_label(raw, zid)


def sender_attachment(name: str) -> bytes:
    """The attachment a publisher puts to name itself: ``{"sender": name}``."""
    return json.dumps({"sender": name}).encode()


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
        obstacles: raw obstacle payloads (validated by the control loop), one queue per sender.
        liveliness: (token key, alive) changes of perception nodes.
        commands: raw command payloads with their sender (``Received``).
    """

    session: zenoh.Session
    obstacles: FairInbox[bytes] = field(default_factory=FairInbox)
    liveliness: Inbox[tuple[str, bool]] = field(default_factory=Inbox)
    commands: Inbox[Received] = field(default_factory=lambda: Inbox(maxsize=64))
    _decls: list = field(default_factory=list)
    _status_pub: zenoh.Publisher | None = None
    _ros2_pubs: dict[str, zenoh.Publisher] = field(default_factory=dict)

    def _on_obstacle(self, sample: Any) -> None:
        if len(sample.payload) > MAX_PAYLOAD_BYTES:
            self.obstacles.reject("oversize")  # refused before anything is copied
            return
        self.obstacles.put(sample.payload.to_bytes(), sender_of(sample))

    def _on_command(self, sample: Any) -> None:
        if len(sample.payload) > MAX_COMMAND_BYTES:
            self.commands.reject("oversize")
            return
        self.commands.put(Received(sample.payload.to_bytes(), sender_of(sample)))

    @classmethod
    def open(cls, config: zenoh.Config, ros2: Ros2Config | None = None) -> GatewayZenoh:
        """Open the session and declare everything; ``ros2`` enabled: a publisher per ROS 2 topic on the
        key zenoh-bridge-ros2dds uses for it (``Ros2Config.key``)."""
        self = cls(zenoh.open(config))
        s = self.session
        self._decls.append(s.declare_subscriber(KEY_OBSTACLES, self._on_obstacle))
        self._decls.append(s.declare_subscriber(KEY_COMMAND, self._on_command))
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
        if ros2 is not None and ros2.enabled:
            for topic in TOPICS:
                self._ros2_pubs[topic] = s.declare_publisher(ros2.key(topic))
        return self

    @property
    def ros2_enabled(self) -> bool:
        """ROS 2 publishers are declared (``publish_ros2`` sends)."""
        return bool(self._ros2_pubs)

    def publish_ros2(self, topic: str, payload: bytes) -> None:
        """Publish one serialized ROS 2 message (CDR with its encapsulation header) for ``topic`` (one of
        ``ros2_topics.TOPICS``); nothing when ROS 2 is off; never raises into the control loop."""
        pub = self._ros2_pubs.get(topic)
        try:
            if pub is not None:
                pub.put(payload)
        except Exception:  # noqa: BLE001 - a dashboard problem must not stop the robot
            pass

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
        for pub in self._ros2_pubs.values():
            try:
                pub.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._ros2_pubs.clear()
        self.session.close()
