"""Time law s*(t) along the path: accelerate to the cruise speed, optionally stop at a given arc length.

The speed follows v(s) = min(v_cruise, sqrt(v0^2 + 2 a s'), sqrt(2 b (s_stop - s))) (s' the distance from
the start of the law), with a faster start above the cruise speed slowed down at 2 ``decel_mps2``. The law
is a short chain of constant-acceleration pieces (closed form: building one costs microseconds, so the
controller can re-time it every cycle) and is evaluated analytically: ``s_at``, ``v_at`` and the inverse
``time_of_s``.

A stop uses the deceleration b = ``stop_decel_mps2`` (default: the scenario's comfort ``decel_mps2``).
When the law cannot stop at ``s_stop_m`` with b from (s0, v0) it brakes at b at once and stops beyond it:
``s_final_m`` is where it really stops and ``overrun_m`` by how much that is past ``s_stop_m``. A law that
starts at rest with ``s_stop_m = s0_m`` holds s0 (v = 0) for ever.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DT_TABLE_S = 0.005
"""Time step of the sampled table ``TimeLaw.t`` / ``.s`` / ``.v`` (plots, tests), s."""


@dataclass(frozen=True)
class SpeedConfig:
    """Speed profile of a scenario.

    Attributes:
        cruise_mps: cruise speed, m/s.
        initial_mps: reference speed at t = 0, m/s (the initial state starts at this speed).
        accel_mps2: acceleration towards the cruise speed, m/s^2.
        decel_mps2: (comfort) deceleration for a stop (end of path, uncrossable obstacle), m/s^2.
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


def travel_time_s(distance_m: float, v0_mps: float, cfg: SpeedConfig) -> float:
    """Time to cover ``distance_m`` from speed v0, accelerating at accel_mps2 up to the cruise speed, s."""
    if distance_m <= 0.0:
        return 0.0
    v0, vc, a = max(v0_mps, 0.0), cfg.cruise_mps, cfg.accel_mps2
    if v0 >= vc:
        return distance_m / v0
    d_acc = (vc * vc - v0 * v0) / (2.0 * a)
    if distance_m <= d_acc:
        return (math.sqrt(v0 * v0 + 2.0 * a * distance_m) - v0) / a
    return (vc - v0) / a + (distance_m - d_acc) / vc


class TimeLaw:
    """s*(t) and v*(t) from t0 on, starting at (s0, v0), with an optional stop at s_stop (module docstring).

    Args:
        cfg: the scenario's speed profile.
        duration_s: end of the sampled table (``t``, ``s``, ``v``) only; the law itself has no end.
        t0_s, s0_m, v0_mps: start time, arc length and speed (v0 None: ``cfg.initial_mps``).
        s_stop_m: stop here (None: cruise for ever).
        stop_decel_mps2: deceleration of the stop, m/s^2 (None: ``cfg.decel_mps2``).
    """

    def __init__(
        self,
        cfg: SpeedConfig,
        duration_s: float,
        t0_s: float = 0.0,
        s0_m: float = 0.0,
        v0_mps: float | None = None,
        s_stop_m: float | None = None,
        stop_decel_mps2: float | None = None,
    ):
        self.cfg = cfg
        self.duration_s = float(duration_s)
        self.t0_s = float(t0_s)
        self.s0_m = float(s0_m)
        v0 = max(float(cfg.initial_mps if v0_mps is None else v0_mps), 0.0)
        self.v0_mps = v0
        self.s_stop_m = s_stop_m
        b = float(cfg.decel_mps2 if stop_decel_mps2 is None else stop_decel_mps2)
        if not b > 0.0:
            raise ValueError(f"stop_decel_mps2 must be > 0, got {b}")
        self.stop_decel_mps2 = b
        vc, a, b_over = cfg.cruise_mps, cfg.accel_mps2, 2.0 * cfg.decel_mps2
        pieces: list[tuple[float, float]] = []  # (duration s, acceleration m/s^2)
        if s_stop_m is None:
            if v0 < vc:
                pieces.append(((vc - v0) / a, a))
            elif v0 > vc:
                pieces.append(((v0 - vc) / b_over, -b_over))
        else:
            d = float(s_stop_m) - self.s0_m
            if v0 * v0 >= 2.0 * b * d - 1e-12:  # cannot stop in time at b (or already there): brake now
                pieces.append((v0 / b, -b))
            elif v0 <= vc:
                # accelerate at a until the braking curve v^2 = 2 b (s_stop - s) (or the cruise speed)
                x_meet = (2.0 * b * d - v0 * v0) / (2.0 * (a + b))
                v_meet = math.sqrt(v0 * v0 + 2.0 * a * x_meet)
                if v_meet <= vc:
                    pieces += [((v_meet - v0) / a, a), (v_meet / b, -b)]
                else:
                    cruise_m = d - (vc * vc - v0 * v0) / (2.0 * a) - vc * vc / (2.0 * b)
                    pieces += [((vc - v0) / a, a), (max(cruise_m, 0.0) / vc, 0.0), (vc / b, -b)]
            else:  # faster than cruise: slow down at 2 decel, then cruise and brake
                x_dn = (v0 * v0 - vc * vc) / (2.0 * b_over)
                if d - x_dn >= vc * vc / (2.0 * b):
                    cruise_m = d - x_dn - vc * vc / (2.0 * b)
                    pieces += [((v0 - vc) / b_over, -b_over), (cruise_m / vc, 0.0), (vc / b, -b)]
                elif b > b_over + 1e-9:  # the braking curve is met while slowing down (b > 2 decel)
                    x_meet = (v0 * v0 - 2.0 * b * d) / (2.0 * (b_over - b))
                    v_meet = math.sqrt(max(v0 * v0 - 2.0 * b_over * x_meet, 0.0))
                    pieces += [((v0 - v_meet) / b_over, -b_over), (v_meet / b, -b)]
                else:  # rounding at the boundary: brake now
                    pieces.append((v0 / b, -b))
        T, S, V, A = [self.t0_s], [self.s0_m], [v0], []
        for dur, acc in pieces:
            dur = max(dur, 0.0)
            A.append(acc)
            T.append(T[-1] + dur)
            S.append(S[-1] + V[-1] * dur + 0.5 * acc * dur * dur)
            V.append(max(V[-1] + acc * dur, 0.0))
        A.append(0.0)  # the last piece lasts for ever (cruise or standstill)
        if s_stop_m is not None:
            V[-1] = 0.0
        self._T, self._S, self._V, self._A = (np.array(v, dtype=float) for v in (T, S, V, A))
        self.s_final_m: float | None = float(S[-1]) if s_stop_m is not None else None
        """Where the law comes to rest, m (None: it never stops)."""
        self.t_stop_s: float = float(T[-1]) if s_stop_m is not None else math.inf
        """When the law comes to rest, s (inf: never)."""
        self.overrun_m: float = 0.0 if s_stop_m is None else max(float(S[-1]) - float(s_stop_m), 0.0)
        """How far past s_stop_m the law stops (it could not stop in time at stop_decel_mps2), m."""
        self._table: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    # ---- evaluation ---------------------------------------------------------------------------------
    def _piece(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t_s, dtype=float)
        # np.minimum / np.maximum: np.clip without its dispatch (a few us a call, 7 calls a cycle)
        i = np.minimum(np.maximum(np.searchsorted(self._T, t, side="right") - 1, 0), len(self._T) - 1)
        return i, np.maximum(t - self._T[i], 0.0)

    def s_at(self, t_s) -> np.ndarray:
        """Reference arc length, m (s0 before t0)."""
        i, dt = self._piece(t_s)
        return self._S[i] + self._V[i] * dt + 0.5 * self._A[i] * dt * dt

    def v_at(self, t_s) -> np.ndarray:
        """Reference speed along the path, m/s (v0 before t0)."""
        i, dt = self._piece(t_s)
        return np.maximum(self._V[i] + self._A[i] * dt, 0.0)

    def time_of_s(self, s_m: float) -> float:
        """When the law reaches arc length s_m, s: t0 for s_m <= s0, inf if it stops before s_m."""
        s_m = float(s_m)
        if not math.isfinite(s_m):
            return math.inf if s_m > 0 else self.t0_s
        if s_m <= self._S[0]:
            return self.t0_s
        if self.s_final_m is not None and s_m > self.s_final_m + 1e-12:
            return math.inf
        i = min(max(int(np.searchsorted(self._S, s_m, side="right")) - 1, 0), len(self._S) - 1)
        ds, v, a = s_m - self._S[i], self._V[i], self._A[i]
        if abs(a) < 1e-12:
            if v <= 0.0:
                return math.inf if ds > 1e-12 else float(self._T[i])
            return float(self._T[i] + ds / v)
        disc = max(v * v + 2.0 * a * ds, 0.0)
        return float(self._T[i] + (math.sqrt(disc) - v) / a)

    # ---- sampled table (plots, tests) ---------------------------------------------------------------
    def _sampled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._table is None:
            n = int(np.ceil(max(self.duration_s - self.t0_s, 0.0) / DT_TABLE_S)) + 2
            t = self.t0_s + DT_TABLE_S * np.arange(n)
            self._table = (t, self.s_at(t), self.v_at(t))
        return self._table

    @property
    def t(self) -> np.ndarray:
        """Sample times t0 .. duration_s every DT_TABLE_S, s."""
        return self._sampled()[0]

    @property
    def s(self) -> np.ndarray:
        """s*(t) at ``t``, m."""
        return self._sampled()[1]

    @property
    def v(self) -> np.ndarray:
        """v*(t) at ``t``, m/s."""
        return self._sampled()[2]
