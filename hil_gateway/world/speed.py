"""Time law s*(t) along the path: accelerate to the cruise speed, optionally stop at a given arc length.

The speed follows v(s) = min(v_cruise, sqrt(v0^2 + 2 a s'), sqrt(2 b (s_stop - s))) (s' the distance from
the start of the law), integrated once on a fine time grid and interpolated afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DT_TABLE_S = 0.005
"""Time step of the stored s*(t) table, s."""


@dataclass(frozen=True)
class SpeedConfig:
    """Speed profile of a scenario.

    Attributes:
        cruise_mps: cruise speed, m/s.
        initial_mps: reference speed at t = 0, m/s (the initial state starts at this speed).
        accel_mps2: acceleration towards the cruise speed, m/s^2.
        decel_mps2: deceleration for a stop (end of path, uncrossable obstacle), m/s^2.
        stop_at_end: decelerate to stand still at the end of the path.
    """

    cruise_mps: float = 1.0
    initial_mps: float = 1.0
    accel_mps2: float = 0.5
    decel_mps2: float = 0.5
    stop_at_end: bool = True

    def validate(self) -> None:
        """Raise ValueError for non-physical values."""
        if not (0.0 < self.cruise_mps <= 2.78):
            raise ValueError(f"cruise_mps must be in (0, 2.78] (10 km/h, Table 1), got {self.cruise_mps}")
        if not (0.0 <= self.initial_mps <= self.cruise_mps):
            raise ValueError(f"initial_mps must be in [0, cruise_mps], got {self.initial_mps}")
        if not (self.accel_mps2 > 0.0 and self.decel_mps2 > 0.0):
            raise ValueError("accel_mps2 and decel_mps2 must be > 0")


class TimeLaw:
    """s*(t) and v*(t) from t0 on, starting at (s0, v0), with an optional stop at s_stop."""

    def __init__(
        self,
        cfg: SpeedConfig,
        duration_s: float,
        t0_s: float = 0.0,
        s0_m: float = 0.0,
        v0_mps: float | None = None,
        s_stop_m: float | None = None,
    ):
        self.cfg = cfg
        self.t0_s = t0_s
        self.s_stop_m = s_stop_m
        v0 = cfg.initial_mps if v0_mps is None else v0_mps
        n = int(np.ceil(max(duration_s - t0_s, 0.0) / DT_TABLE_S)) + 2
        t = t0_s + DT_TABLE_S * np.arange(n)
        s = np.empty(n)
        v = np.empty(n)
        s[0], v[0] = s0_m, v0
        for k in range(n - 1):
            target = cfg.cruise_mps
            if s_stop_m is not None:
                target = min(target, float(np.sqrt(2.0 * cfg.decel_mps2 * max(s_stop_m - s[k], 0.0))))
            v[k + 1] = float(
                np.clip(target, v[k] - 2.0 * cfg.decel_mps2 * DT_TABLE_S, v[k] + cfg.accel_mps2 * DT_TABLE_S)
            )
            v[k + 1] = max(v[k + 1], 0.0)
            s[k + 1] = s[k] + 0.5 * (v[k] + v[k + 1]) * DT_TABLE_S
            if s_stop_m is not None and s[k + 1] >= s_stop_m - 1e-4:
                s[k + 1 :] = max(s_stop_m, s[k])
                v[k + 1 :] = 0.0
                break
        self.t = t
        self.s = s
        self.v = v

    def s_at(self, t_s) -> np.ndarray:
        """Reference arc length, m (held at the last value after the table ends)."""
        return np.interp(t_s, self.t, self.s)

    def v_at(self, t_s) -> np.ndarray:
        """Reference speed along the path, m/s."""
        return np.interp(t_s, self.t, self.v)
