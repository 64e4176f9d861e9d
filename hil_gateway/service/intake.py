"""What zenoh's threads handed over, taken in once per cycle (step 4 of the gateway cycle, docs/service.md).

Obstacle events go through the ``ObstacleTable`` (schema-v1 validation, freshness against the perception
clock); the ones it accepted or rejected since the last cycle record are kept for that record.
Liveliness changes go to the table; operator commands are parsed (a bad one is counted and dropped).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import Any

from hil_gateway.control.types import ControlCommand
from hil_gateway.perception.obstacles import ObstacleTable
from hil_gateway.perception.zenoh_link import parse_command
from hil_gateway.service.record import AcceptedObstacle
from hil_gateway.service.scheduler import CycleTick
from hil_gateway.service.supervisor import Mode
from hil_gateway.world.obstacles import ObstacleEvent


def perception_needed(required: str, last_command: ControlCommand | None, mode: Mode) -> bool:
    """Does the robot depend on perception now? ``required``: "always", "never" or "behaviour" (any
    behaviour but plain tracking, while running)."""
    if required in ("always", "never"):
        return required == "always"
    cmd = last_command
    return cmd is not None and cmd.behaviour not in ("track", "") and mode is Mode.RUNNING


class ZenohIntake:
    """The zenoh inboxes -> the obstacle table and the operator's commands.

    Args:
        obstacles: the gateway's obstacle table (its ``on_accept`` is taken over here).
        link: the zenoh endpoints (``GatewayZenoh`` or anything with the ``obstacles``, ``liveliness``
            and ``commands`` inboxes), or None: nothing arrives.
        perception_clock: the obstacle stamps' clock at a cycle, s.

    Attributes:
        now_s: the perception clock at the latest poll, s.
        errors: ``bad_command`` count.
    """

    def __init__(
        self, obstacles: ObstacleTable, link: Any, perception_clock: Callable[[CycleTick], float]
    ) -> None:
        self.obstacles = obstacles
        self.link = link
        self.perception_clock = perception_clock
        self.now_s = 0.0
        self.errors: Counter = Counter()
        self._accepted: list[AcceptedObstacle] = []
        self._rejects: list[str] = []
        obstacles.on_accept = self._on_accept

    def _on_accept(self, event: ObstacleEvent, clock_s: float) -> None:
        self._accepted.append(AcceptedObstacle(event, clock_s))

    def poll(self, tick: CycleTick) -> list[str]:
        """Take in everything that arrived; returns the valid operator commands, in order."""
        z = self.link
        if z is None:
            return []
        for key, alive in z.liveliness.drain():
            self.obstacles.liveliness(key, alive)
        self.now_s = self.perception_clock(tick)
        rejected = self.obstacles.ingest(z.obstacles.drain(), self.now_s)
        self._rejects.extend(r.reason for r in rejected)
        commands = []
        for payload in z.commands.drain():
            try:
                commands.append(parse_command(payload))
            except ValueError:
                self.errors["bad_command"] += 1
        return commands

    def take_obstacle_news(self) -> tuple[list[AcceptedObstacle], list[str]]:
        """Events accepted and rejection reasons since the previous call (for the cycle record)."""
        out = (self._accepted, self._rejects)
        self._accepted, self._rejects = [], []
        return out
