"""What zenoh's threads handed over, taken in once per cycle (step 4 of the gateway cycle, docs/service.md).

Obstacle events go through the ``ObstacleTable`` (schema-v1 validation, freshness against the perception
clock, rate limit per id); at most ``max_events_per_cycle`` are taken per cycle, in turn per sender. The
ones accepted or rejected since the last cycle record are kept for that record. Liveliness changes go to
the table; operator commands are parsed (a bad one is counted and dropped) and every command, good or
bad, is logged with its sender (``CommandLog``: a ring of the newest, a count per sender).
"""

from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from hil_gateway.control.types import ControlCommand
from hil_gateway.perception.obstacles import ObstacleTable
from hil_gateway.perception.zenoh_link import ANONYMOUS, Received, parse_command
from hil_gateway.service.record import AcceptedObstacle
from hil_gateway.service.scheduler import CycleTick
from hil_gateway.service.supervisor import Mode, Supervisor
from hil_gateway.world.obstacles import ObstacleEvent


def perception_needed(required: str, last_command: ControlCommand | None, mode: Mode) -> bool:
    """Does the robot depend on perception now? ``required``: "always", "never" or "behaviour" (any
    behaviour but plain tracking, while running)."""
    if required in ("always", "never"):
        return required == "always"
    cmd = last_command
    return cmd is not None and cmd.behaviour not in ("track", "") and mode is Mode.RUNNING


COMMANDS_KEPT = 64  # newest commands kept in the log
MAX_SENDERS = 64  # distinct senders counted; further ones are counted under "other"


class CommandLog:
    """Every operator command with its sender: a ring of the newest and a bounded count per sender.

    Attributes:
        entries: (service clock s, sender, command or "bad", outcome) of the newest COMMANDS_KEPT.
        by_sender: sender -> commands (good and bad).
    """

    def __init__(self) -> None:
        self.entries: deque[tuple[float, str, str, str]] = deque(maxlen=COMMANDS_KEPT)
        self.by_sender: Counter = Counter()

    def add(self, t_s: float, sender: str, command: str, outcome: str) -> None:
        key = sender if sender in self.by_sender or len(self.by_sender) < MAX_SENDERS else "other"
        self.by_sender[key] += 1
        self.entries.append((float(t_s), sender, command, outcome))

    def summary(self, latest: int = 8) -> dict[str, Any]:
        """For the status message: count per sender, the newest few entries."""
        return {
            "by_sender": dict(self.by_sender),
            "latest": [list(e) for e in list(self.entries)[-latest:]],
        }


def default_perception_clock(lockstep: bool) -> Callable[[CycleTick], float]:
    """The obstacle stamps' clock when none is given: lockstep, the cycle clock; realtime, time.time, s."""
    return (lambda tick: tick.t_s) if lockstep else (lambda tick: time.time())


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
        command_log: every command with its sender (the gateway adds the outcome of the good ones).
    """

    def __init__(
        self, obstacles: ObstacleTable, link: Any, perception_clock: Callable[[CycleTick], float]
    ) -> None:
        self.obstacles = obstacles
        self.link = link
        self.perception_clock = perception_clock
        self.now_s = 0.0
        self.errors: Counter = Counter()
        self.command_log = CommandLog()
        self._accepted: list[AcceptedObstacle] = []
        self._rejects: list[str] = []
        obstacles.on_accept = self._on_accept

    def _on_accept(self, event: ObstacleEvent, clock_s: float) -> None:
        self._accepted.append(AcceptedObstacle(event, clock_s))

    def poll(self, tick: CycleTick, clock_s: float | None = None) -> list[tuple[str, str]]:
        """Take in what arrived (obstacles: at most ``max_events_per_cycle``, judged at ``clock_s``, the
        perception clock of the cycle; None: read it now); returns the operator commands as (command,
        sender) in order of arrival, command "bad" for a message that is none (counted here; the gateway
        logs each with its outcome)."""
        z = self.link
        if z is None:
            return []
        for key, alive in z.liveliness.drain(MAX_SENDERS):
            self.obstacles.liveliness(key, alive)
        self.now_s = self.perception_clock(tick) if clock_s is None else clock_s
        batch = z.obstacles.drain(self.obstacles.config.max_events_per_cycle)
        rejected = self.obstacles.ingest(batch, self.now_s)
        self._rejects.extend(r.reason for r in rejected)
        commands = []
        for item in z.commands.drain(COMMANDS_KEPT):
            payload, sender = (item.payload, item.sender) if isinstance(item, Received) else (item, ANONYMOUS)
            try:
                commands.append((parse_command(payload), sender))
            except ValueError:
                self.errors["bad_command"] += 1
                commands.append(("bad", sender))
        return commands

    def apply_command(self, cmd: str, sender: str, now_s: float, supervisor: Supervisor, master: Any) -> None:
        """'resume' (supervisor resume request, and a fault reset of ``master``) or 'stop' ("bad": a
        message that was none), logged with its sender and outcome in ``command_log``."""
        outcome = "rejected"
        if cmd == "resume":
            outcome = "accepted" if supervisor.request_resume(now_s) else "refused"
            master.request_fault_reset()
        elif cmd == "stop":
            supervisor.request_stop()
            outcome = "done"
        self.command_log.add(now_s, sender, cmd, outcome)

    def inbox_drops(self) -> dict[str, dict[str, int]]:
        """Inbox -> reason -> messages not stored (full, oversize), for the status."""
        z = self.link
        if z is None:
            return {}
        return {name: dict(getattr(z, name).rejected) for name in ("obstacles", "commands", "liveliness")}

    def take_obstacle_news(self) -> tuple[list[AcceptedObstacle], list[str]]:
        """Events accepted and rejection reasons since the previous call (for the cycle record)."""
        out = (self._accepted, self._rejects)
        self._accepted, self._rejects = [], []
        return out
