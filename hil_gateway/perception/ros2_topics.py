"""Which ROS 2 topics the gateway publishes through zenoh, and on which zenoh keys (docs/service.md).

zenoh-bridge-ros2dds routes a ROS 2 topic ``/a/b`` to the zenoh key ``a/b`` (the name without its leading
slash), under the bridge's ``namespace`` when one is configured (namespace ``/bot1``: key ``bot1/a/b``;
the bridge's ``ros2_name_to_key_expr``). A zenoh publication on that key becomes the ROS 2 topic for the
DDS readers the bridge serves, as the serialized sample it carries (CDR, perception.ros2_cdr).

``[zenoh]`` keys of gateway.toml: ``ros2`` (on/off), ``ros2_prefix`` (the bridge's namespace without
its leading slash, "" = none), ``ros2_frame_id`` (the fixed frame of the pose and the obstacles).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from hil_gateway.errors import ConfigError
from hil_gateway.perception.ros2_cdr import TYPE_DIAGNOSTIC_ARRAY, TYPE_MARKER_ARRAY, TYPE_ODOMETRY

#: ROS 2 topic -> message type of what the gateway publishes
TOPIC_ODOMETRY = "/bitnaza/odom"
TOPIC_OBSTACLES = "/bitnaza/obstacles"
TOPIC_DIAGNOSTICS = "/diagnostics"
TOPICS: dict[str, str] = {
    TOPIC_ODOMETRY: TYPE_ODOMETRY,
    TOPIC_OBSTACLES: TYPE_MARKER_ARRAY,
    TOPIC_DIAGNOSTICS: TYPE_DIAGNOSTIC_ARRAY,
}
BODY_FRAME = "base_link"

_CHUNK = r"[A-Za-z0-9_~-]+"
_PREFIX_RE = re.compile(rf"(?:{_CHUNK}(?:/{_CHUNK})*)?")
_FRAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_/]{0,63}")


class Ros2ConfigError(ConfigError):
    """Invalid ROS 2 settings in [zenoh]."""


@dataclass(frozen=True)
class Ros2Config:
    """The ROS 2 view of the gateway on zenoh (``[zenoh] ros2*`` keys).

    Attributes:
        enabled: publish odometry, obstacle markers and diagnostics as ROS 2 messages (``ros2``).
        prefix: zenoh key prefix: the namespace of the zenoh-bridge-ros2dds that serves the ROS 2 side,
            without the leading slash ("" = a bridge without namespace; ``ros2_prefix``).
        frame_id: fixed frame of the pose and of the obstacles: the scenario's local ENU frame, REP 105
            "map" (``ros2_frame_id``).
    """

    enabled: bool = True
    prefix: str = ""
    frame_id: str = "map"

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise Ros2ConfigError("must be true or false", table="zenoh", key="ros2")
        if not isinstance(self.prefix, str) or not _PREFIX_RE.fullmatch(self.prefix):
            raise Ros2ConfigError(
                f"must be a zenoh key prefix like 'bot1' or 'fleet/bot1' (no leading or trailing '/', "
                f"no wildcards), got {self.prefix!r}",
                table="zenoh",
                key="ros2_prefix",
            )
        if not isinstance(self.frame_id, str) or not _FRAME_RE.fullmatch(self.frame_id):
            raise Ros2ConfigError(
                f"must be a ROS frame name like 'map', got {self.frame_id!r}",
                table="zenoh",
                key="ros2_frame_id",
            )

    def key(self, topic: str) -> str:
        """The zenoh key zenoh-bridge-ros2dds uses for the ROS 2 ``topic`` (``/a/b`` -> ``[prefix/]a/b``)."""
        return ros2_key(topic, self.prefix)


def ros2_key(topic: str, prefix: str = "") -> str:
    """zenoh key of a ROS 2 topic as zenoh-bridge-ros2dds maps it: the name without its leading slash,
    after the bridge's namespace (without its slash) when there is one."""
    if not topic.startswith("/") or topic.endswith("/") or "//" in topic:
        raise ValueError(f"not an absolute ROS 2 topic name: {topic!r}")
    name = topic[1:]
    return f"{prefix}/{name}" if prefix else name
