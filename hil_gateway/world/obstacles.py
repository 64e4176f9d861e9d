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
    """

    id: str
    stamp_s: float
    s_m: float
    lateral_m: float
    width_m: float
    height_m: float
    length_m: float
    kind: str = "unknown"
