"""Perception stand-in: the emulator knows the world, so it plays the robot's perception node.

Every ``period_s`` of plant time it measures ``Scenario.visible_obstacles`` at the plant's true pose
(detection range configurable) and, ``latency_s`` later, publishes each obstacle as a schema-v1 event
(docs/perception.md) on ``bitnaza/perception/obstacles``, stamped with the measurement time. Like a real
perception node it holds a liveliness token ``bitnaza/perception/alive/<name>``.

For fault tests it can be told to publish garbage instead of events, or to go silent (token withdrawn,
nothing published).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from hil_gateway.perception.schema import encode_obstacle_event
from hil_gateway.perception.zenoh_link import KEY_OBSTACLES, KEY_PERCEPTION_ALIVE, sender_attachment
from hil_gateway.world.scenario import Scenario

GARBAGE = b'{"schema_version": 1, "id": "x", "width_m": "wide"}'


@dataclass(frozen=True)
class PerceptionStandInConfig:
    """Behaviour of the stand-in.

    Attributes:
        period_s: measurement period, s (10 Hz default, a typical lidar rate).
        latency_s: delay from measurement to publication, s.
        detection_range_m: how far ahead along the path obstacles are seen, m (None: the scenario's).
        name: node name in the liveliness key.
    """

    period_s: float = 0.1
    latency_s: float = 0.1
    detection_range_m: float | None = None
    name: str = "standin"

    def __post_init__(self) -> None:
        if not (self.period_s > 0 and self.latency_s >= 0):
            raise ValueError("perception stand-in: period_s must be > 0 and latency_s >= 0")
        if self.detection_range_m is not None and not self.detection_range_m > 0:
            raise ValueError("perception stand-in: detection_range_m must be > 0")


class PerceptionStandIn:
    """Measurement, latency and publication logic, independent of zenoh (``publish`` is any callable).

    Args:
        scenario: the world.
        config: rates, latency, range.
        publish: called with each message (bytes) when it is due.
        stamp_offset_s: added to plant time to form ``stamp_s`` (0 in lockstep; Unix time minus plant time
            in realtime runs, so stamps are in the gateway's wall clock: the plant side passes it to each
            ``step``, as the realtime plant's clock origin moves).
    """

    def __init__(
        self,
        scenario: Scenario,
        config: PerceptionStandInConfig,
        publish: Callable[[bytes], None],
        stamp_offset_s: float = 0.0,
    ) -> None:
        if config.detection_range_m is not None:
            scenario = dataclasses.replace(scenario, detection_range_m=config.detection_range_m)
        self.scenario = scenario
        self.config = config
        self.publish = publish
        self.stamp_offset_s = stamp_offset_s
        self.garbage = False
        self.silent = False
        self.published = 0
        self._next_measure_s: float | None = None
        self._pending: deque[tuple[float, bytes]] = deque()

    def step(
        self, t_s: float, X_m: float, Y_m: float, psi_rad: float, stamp_offset_s: float | None = None
    ) -> int:
        """Advance to plant time ``t_s`` at the true pose; returns the number of messages published.
        ``stamp_offset_s``, when given, replaces ``self.stamp_offset_s`` first (a realtime plant's Unix
        time at plant time 0, which moves when the plant falls behind and skips)."""
        if stamp_offset_s is not None:
            self.stamp_offset_s = stamp_offset_s
        if self._next_measure_s is None:
            self._next_measure_s = t_s
        while t_s >= self._next_measure_s - 1e-12:
            t_m = self._next_measure_s
            for ev in self.scenario.visible_obstacles(X_m, Y_m, psi_rad, t_m + self.stamp_offset_s):
                self._pending.append((t_m + self.config.latency_s, encode_obstacle_event(ev)))
            self._next_measure_s += self.config.period_s
        sent = 0
        while self._pending and self._pending[0][0] <= t_s + 1e-12:
            _, payload = self._pending.popleft()
            if self.silent:
                continue
            self.publish(GARBAGE if self.garbage else payload)
            sent += 1
        self.published += sent
        return sent


class ZenohPerceptionStandIn:
    """The stand-in on zenoh: a publisher on the obstacle key and a liveliness token."""

    def __init__(
        self, session: zenoh.Session, core_factory: Callable[[Callable[[bytes], None]], PerceptionStandIn]
    ):
        self.session = session
        self._pub = session.declare_publisher(KEY_OBSTACLES)
        self.core = core_factory(self._publish)
        self._attachment = sender_attachment(self.core.config.name)
        self._token: zenoh.LivelinessToken | None = session.liveliness().declare_token(
            f"{KEY_PERCEPTION_ALIVE}/{self.core.config.name}"
        )

    def _publish(self, payload: bytes) -> None:
        self._pub.put(payload, attachment=self._attachment)

    def step(
        self, t_s: float, X_m: float, Y_m: float, psi_rad: float, stamp_offset_s: float | None = None
    ) -> int:
        return self.core.step(t_s, X_m, Y_m, psi_rad, stamp_offset_s)

    def go_silent(self) -> None:
        """Stop publishing and withdraw the liveliness token (perception 'goes away')."""
        self.core.silent = True
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def come_back(self) -> None:
        """After ``go_silent``: publish again and re-declare the liveliness token."""
        self.core.silent = False
        if self._token is None:
            self._token = self.session.liveliness().declare_token(
                f"{KEY_PERCEPTION_ALIVE}/{self.core.config.name}"
            )

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        self._pub.undeclare()
