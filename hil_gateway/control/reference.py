"""The reference x*(t) the MPC tracks, kept consistent with where the robot is (docs/controller.md).

``ReferenceManager`` owns the time law s*(t) (``hil_gateway.world.speed.TimeLaw``) and, every cycle:

1. projects the measured X, Y onto the path (``Progress``: arc length, lateral offset, speed along it);
2. lag monitor: lag = s*(t) - s_robot; ``lag_exceeded`` when it is above ``lag_bound_m`` (the service's
   supervisor turns that into a safe stop); a robot more than ``retime_lag_m`` behind is not chased:
   the law is re-timed from the robot's arc length and speed (it ramps back to the cruise speed);
3. stop target: the nearest of the end of the path and the planner's stop requests (uncrossable
   obstacles, gates, moving obstacles). When it changes the law is rebuilt from the reference's own
   state: a stop that fits the comfort deceleration uses it; a nearer one brakes with the deceleration
   it needs, up to ``a_hard`` (a fraction of what the tires transmit, traction-limited); one that cannot
   be made even so brakes at ``a_hard`` at once (``overrun_m`` past the latest acceptable point is
   counted). A stop is never moved beyond its obstacle to suit the comfort deceleration;
4. standstill hold: once the law stands still and the robot has come to rest near it, the reference
   holds the robot's own arc length (v = 0): the MPC is not asked to creep back a few centimetres.

``reset`` restarts the law from the measured state (cold start, resume after a safe stop).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hil_gateway.control.behaviours import Progress, StopRequest
from hil_gateway.world.path import Path
from hil_gateway.world.speed import SpeedConfig, TimeLaw

OVERRUN_COUNT_M = 0.02
"""A stop that ends more than this past its latest acceptable point is counted (``overruns``), m."""
LAW_TABLE_S = 60.0
"""Length of the sampled table of a re-timed law (plots only; the law itself is analytic), s."""


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference management (module docstring).

    Attributes:
        retime_lag_m: a robot further than this behind its reference gets the law re-timed from its own
            arc length and speed, m (None: never; the MPC chases the reference).
        lag_bound_m: the lag monitor's bound: ``lag_exceeded`` above it, m.
        hard_decel_fraction: hardest braking of the reference = this x the deceleration the bounded motor
            torque and the tire's peak friction allow on the surface (traction-limited, not comfort).
        rebuild_tol_m: a stop target that moves by less than this keeps the current law, m.
        hold_capture_m: the standstill hold takes the robot's arc length when it is at rest within this of
            where the law stands still, m.
        hold_speed_mps: "at rest" for the standstill hold, m/s.
        project_window_m: the projection searches +-this around the previous arc length, m.
    """

    retime_lag_m: float | None = 0.5
    lag_bound_m: float = 1.0
    hard_decel_fraction: float = 0.6
    rebuild_tol_m: float = 0.05
    hold_capture_m: float = 0.1
    hold_speed_mps: float = 0.05
    project_window_m: float = 5.0

    def validate(self) -> None:
        """Raise ValueError on inconsistent values."""
        if self.retime_lag_m is not None and not self.retime_lag_m > 0.0:
            raise ValueError("retime_lag_m must be > 0 or None")
        if not self.lag_bound_m > 0.0 or not 0.0 < self.hard_decel_fraction <= 1.0:
            raise ValueError("lag_bound_m must be > 0 and hard_decel_fraction in (0, 1]")


@dataclass
class ReferenceStatus:
    """What one ``update`` found and did (reported in ControlCommand.info)."""

    lag_m: float = 0.0
    lag_exceeded: bool = False
    retimed: bool = False
    rebuilt: bool = False
    holding: bool = False
    stop_kind: str = ""
    overrun_m: float = 0.0


def offset_reference(
    path: Path, s_m: np.ndarray, y: np.ndarray, dy: np.ndarray, ddy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Poses (n, 3) and signed curvature (n,) of the curve at lateral offset y(s) from the path.

    With a = 1 - kappa y and b = y' (P(s) + y(s) N(s), N the path's left normal): heading
    psi + atan2(b, a), curvature (kappa + (a b' - b a') / (a^2 + b^2)) / sqrt(a^2 + b^2), a' ~ -kappa y'
    (the path's own curvature change is neglected).
    """
    poses = path.poses_at(s_m)
    kappa = np.asarray(path.curvature_at(s_m), dtype=float)
    if not np.any(y) and not np.any(dy):
        return poses, kappa
    psi = poses[:, 2]
    a = 1.0 - kappa * y
    a_d = -kappa * dy
    out = poses.copy()
    out[:, 0] -= np.sin(psi) * y
    out[:, 1] += np.cos(psi) * y
    out[:, 2] = psi + np.arctan2(dy, a)
    n2 = a * a + dy * dy
    k_eff = (kappa + (a * ddy - dy * a_d) / n2) / np.sqrt(n2)
    return out, k_eff


class ReferenceManager:
    """The time law and what keeps it consistent with the robot (module docstring).

    Args:
        path: the reference path.
        speed: the scenario's speed profile.
        law: the initial law (the scenario's).
        a_hard_mps2: hardest deceleration the reference may ask for, m/s^2.
        cfg: ReferenceConfig.
        end_target: stop at the end of the path (the scenario's ``stop_at_end``).
    """

    def __init__(
        self,
        path: Path,
        speed: SpeedConfig,
        law: TimeLaw,
        a_hard_mps2: float,
        cfg: ReferenceConfig | None = None,
        end_target: bool = True,
    ):
        self.cfg = cfg or ReferenceConfig()
        self.cfg.validate()
        self.path = path
        self.speed = speed
        self.law = law
        self.a_hard_mps2 = float(max(a_hard_mps2, speed.decel_mps2))
        self.end = StopRequest(path.length_m, path.length_m + self.cfg.hold_capture_m, "end", "path")
        self.end_target = end_target
        self.target: StopRequest | None = self.end if end_target else None
        self._latched = False
        self._s_hint: float | None = None
        self.retimes = 0
        self.lag_exceeded = 0
        self.max_lag_m = 0.0
        self.overruns = 0

    # ---- where the robot is -----------------------------------------------------------------------
    def progress(self, x: np.ndarray) -> Progress:
        """Projection of the state x (10,) onto the path: arc length, lateral offset, speed along it."""
        window = self.cfg.project_window_m if self._s_hint is not None else None
        s, lat = self.path.project(float(x[0]), float(x[1]), self._s_hint, window)
        self._s_hint = s
        rel = float(x[2]) - float(self.path.pose_at(s)[2])
        v = float(x[3]) * math.cos(rel) - float(x[4]) * math.sin(rel)
        return Progress(s_m=float(s), lateral_m=float(lat), v_mps=v)

    def brake_distance_m(self, v_mps: float) -> float:
        """Distance to stop from v with the hardest allowed braking, m."""
        return max(v_mps, 0.0) ** 2 / (2.0 * self.a_hard_mps2)

    # ---- the law ------------------------------------------------------------------------------------
    def _nearest(self, requests: Sequence[StopRequest]) -> StopRequest | None:
        cands = list(requests) + ([self.end] if self.end_target else [])
        return min(cands, key=lambda r: r.s_m) if cands else None

    def _build(self, t_s: float, s0: float, v0: float, target: StopRequest | None) -> float:
        """Replace the law by one from (t_s, s0, v0) to ``target``; returns the overrun past its limit, m."""
        v0 = max(v0, 0.0)
        dur = t_s + LAW_TABLE_S
        self._latched = False
        if target is None:
            self.law = TimeLaw(self.speed, dur, t0_s=t_s, s0_m=s0, v0_mps=v0)
            return 0.0
        d = target.s_m - s0
        b = self.speed.decel_mps2
        if v0 * v0 <= 2.0 * b * d + 1e-12:  # the comfort deceleration makes it
            self.law = TimeLaw(self.speed, dur, t0_s=t_s, s0_m=s0, v0_mps=v0, s_stop_m=target.s_m)
            return 0.0
        need = v0 * v0 / (2.0 * d) if d > 1e-6 else math.inf
        if need <= self.a_hard_mps2:  # brake now with the deceleration it needs
            self.law = TimeLaw(
                self.speed, dur, t0_s=t_s, s0_m=s0, v0_mps=v0, s_stop_m=target.s_m, stop_decel_mps2=need
            )
            return 0.0
        # cannot be made: brake as hard as allowed, at once (a stop behind the reference holds it there)
        s_stop = s0 + self.brake_distance_m(v0)
        self.law = TimeLaw(
            self.speed, dur, t0_s=t_s, s0_m=s0, v0_mps=v0, s_stop_m=s_stop, stop_decel_mps2=self.a_hard_mps2
        )
        return max(s_stop - target.limit_m, 0.0)

    def _changed(self, new: StopRequest | None) -> bool:
        old = self.target
        if (old is None) != (new is None):
            return True
        if old is None or new is None:
            return False
        return abs(new.s_m - old.s_m) > self.cfg.rebuild_tol_m

    def update(
        self, t_s: float, progress: Progress | None, requests: Sequence[StopRequest], speed_mps: float
    ) -> ReferenceStatus:
        """One cycle: lag monitor, re-timing, stop target, standstill hold (module docstring).

        ``progress`` None (bad state): only the stop target is updated. ``speed_mps``: the robot's
        speed (|v|, m/s) for the standstill check.
        """
        st = ReferenceStatus()
        s_ref, v_ref = float(self.law.s_at(t_s)), float(self.law.v_at(t_s))
        target = self._nearest(requests)
        if progress is not None:
            st.lag_m = s_ref - progress.s_m
            self.max_lag_m = max(self.max_lag_m, st.lag_m)
            if st.lag_m > self.cfg.lag_bound_m:
                st.lag_exceeded = True
                self.lag_exceeded += 1
            if self.cfg.retime_lag_m is not None and st.lag_m > self.cfg.retime_lag_m:
                st.overrun_m = self._build(t_s, progress.s_m, progress.v_mps, target)
                self.target = target
                st.retimed = st.rebuilt = True
                self.retimes += 1
        if not st.rebuilt and self._changed(target):
            st.overrun_m = self._build(t_s, s_ref, v_ref, target)
            self.target = target
            st.rebuilt = True
        if st.overrun_m > OVERRUN_COUNT_M:
            self.overruns += 1
        law = self.law
        if (
            progress is not None
            and not self._latched
            and law.s_final_m is not None
            and t_s >= law.t_stop_s
            and abs(progress.s_m - law.s_final_m) <= self.cfg.hold_capture_m
            and speed_mps < self.cfg.hold_speed_mps
        ):
            limit = self.target.limit_m if self.target is not None else math.inf
            s_hold = min(progress.s_m, limit)
            self.law = TimeLaw(
                self.speed, t_s + LAW_TABLE_S, t0_s=t_s, s0_m=s_hold, v0_mps=0.0, s_stop_m=s_hold
            )
            self._latched = True
        st.holding = self._latched
        st.stop_kind = self.target.kind if self.target is not None else ""
        return st

    def reset(self, t_s: float, progress: Progress, requests: Sequence[StopRequest] = ()) -> None:
        """Restart the law at the robot's arc length and speed along the path (cold start, resume)."""
        self.target = self._nearest(requests)
        self._build(t_s, progress.s_m, progress.v_mps, self.target)
