"""A perceived obstacle: the value perception hands to the controller (schema v1, docs/perception.md)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ObstacleEvent:
    """One obstacle as perception reports it (schema v1, see docs/perception.md).

    Attributes:
        id: perception's track id, stable while the obstacle is tracked.
        stamp_s: time of the measurement, s (clock of the run: sim time or Unix time on the robot).
        s_m: position of the obstacle's near edge along the reference path, m.
        lateral_m: lateral offset of the obstacle's centre from the path, m, left positive.
        width_m: extent across the path, m (d_s in eq 9).
        height_m: height above ground, m.
        length_m: extent along the path, m.
        kind: "box", "pedestrian", "unknown", ...
        vel_s_mps: velocity along the path at stamp_s, m/s (0: static; optional, schema v1).
        vel_lateral_mps: velocity across the path at stamp_s, m/s, left positive (0: static).
    """

    id: str
    stamp_s: float
    s_m: float
    lateral_m: float
    width_m: float
    height_m: float
    length_m: float
    kind: str = "unknown"
    vel_s_mps: float = 0.0
    vel_lateral_mps: float = 0.0

    @property
    def moving_speed_mps(self) -> float:
        """|velocity| in the path frame, m/s."""
        return float((self.vel_s_mps**2 + self.vel_lateral_mps**2) ** 0.5)

    def predicted(self, t_s: float) -> tuple[float, float]:
        """(s_m of the near edge, lateral_m of the centre) at time t_s, constant velocity from stamp_s."""
        dt = t_s - self.stamp_s
        return self.s_m + self.vel_s_mps * dt, self.lateral_m + self.vel_lateral_mps * dt
