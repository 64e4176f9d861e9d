"""Event trigger Gamma(t) (eq 9) and the behaviour string (alpha_i, t_i) (eqs 10-11).

For each perceived obstacle the trigger decides how to cross it:

=========  ==========================================================  =====
decision   condition (d_req = required track, c_req = required clearance)  Gamma
=========  ==========================================================  =====
clear      obstacle entirely outside the wheels' outer flanks at d0     0
pass       d_req <= d0 and c_req <= nominal clearance                   0
raise      d_req <= d0 and nominal < c_req <= max clearance             0
widen      d0 < d_req <= d0 + Delta d_max and c_req <= max clearance    1 while d changes
stop       anything else: the controller must not try to cross          0
passed     (planning) the reference is already past the obstacle        0
=========  ==========================================================  =====

d_req = 2 (|lateral| + width / 2) + wheel width + 2 lateral clearance: eq 9's d_s made concrete (the
wheels' inner flanks must clear the obstacle's edges). c_req = height + vertical margin. A widen or raise
plan is a string of behaviours: ramp (widen/raise), hold (wide/raised) while any wheel or the body is over
the obstacle, ramp back (restore/lower), each switch time t_i becoming a horizon cut (eq 13). Gamma = 1
only during the track ramps, where the prediction model is time-varying (d(t) per stage). An obstacle
seen too late for its adjustment to complete in time (perception latency, short range) becomes a stop;
one already behind the robot (its far edge plus the robot's reach behind the reference) is "passed" and
ignored. An obstacle the reference never reaches (beyond the path's end) gets infinite switch times,
i.e. no behaviour.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hil_gateway.model.params import RobotParams
from hil_gateway.world.obstacles import ObstacleEvent


@dataclass(frozen=True)
class RobotGeometry:
    """What the trigger needs to know about the robot (SI; from RobotParams via from_params)."""

    wheelbase_m: float
    track_nominal_m: float
    track_stretch_max_m: float
    wheel_width_m: float
    wheel_radius_m: float
    body_length_m: float
    clearance_nominal_m: float
    raise_max_m: float
    lateral_clearance_m: float

    @classmethod
    def from_params(cls, params: RobotParams) -> RobotGeometry:
        """From hil_gateway.model.params.RobotParams."""
        return cls(
            wheelbase_m=params.wheelbase_m,
            track_nominal_m=params.track_nominal_m,
            track_stretch_max_m=params.track_stretch_max_m,
            wheel_width_m=params.wheel_width_m,
            wheel_radius_m=params.wheel_radius_m,
            body_length_m=params.length_m,
            clearance_nominal_m=params.clearance_nominal_m,
            raise_max_m=params.raise_max_m,
            lateral_clearance_m=params.lateral_clearance_m,
        )

    @property
    def front_reach_m(self) -> float:
        """How far the robot reaches ahead of its centre (wheel or body), m."""
        return max(self.wheelbase_m / 2.0 + self.wheel_radius_m, self.body_length_m / 2.0)


@dataclass(frozen=True)
class TriggerConfig:
    """Margins and rates of the behaviours.

    Attributes:
        height_margin_m: free gap wanted between the obstacle's top and the body's underside, m.
        along_margin_m: distance before the obstacle at which an adjustment must be complete (and after
            it before the restore starts), m.
        track_rate_mps: rate of change of the track width during widen/restore, m/s (both sides).
        raise_rate_mps: body raise/lower rate, m/s.
        stop_gap_m: gap between the robot's front and an uncrossable obstacle when stopped, m.
        replan_tol_m: a not-yet-started plan is redone when the obstacle moves/grows by more than this.
        late_tolerance_s: an obstacle first seen so late that its adjustment would be complete more than
            this after the robot must be ready is not crossed: the plan becomes a stop.
    """

    height_margin_m: float = 0.05
    along_margin_m: float = 0.5
    track_rate_mps: float = 0.15
    raise_rate_mps: float = 0.15
    stop_gap_m: float = 1.0
    replan_tol_m: float = 0.05
    late_tolerance_s: float = 0.1


def required_track_m(ob: ObstacleEvent, geom: RobotGeometry) -> float:
    """Track width (wheel centre to centre) that straddles the obstacle, m (eq 9's d_s)."""
    half = abs(ob.lateral_m) + ob.width_m / 2.0
    return 2.0 * (half + geom.lateral_clearance_m) + geom.wheel_width_m


def decide(ob: ObstacleEvent, geom: RobotGeometry, cfg: TriggerConfig) -> str:
    """The decision table above: "clear" | "pass" | "raise" | "widen" | "stop"."""
    inner = abs(ob.lateral_m) - ob.width_m / 2.0
    if inner > geom.track_nominal_m / 2.0 + geom.wheel_width_m / 2.0 + geom.lateral_clearance_m:
        return "clear"
    d_req = required_track_m(ob, geom)
    c_req = ob.height_m + cfg.height_margin_m
    c_max = geom.clearance_nominal_m + geom.raise_max_m
    eps = 1e-9  # boundaries are inclusive up to rounding
    if c_req > c_max + eps:
        return "stop"
    if d_req <= geom.track_nominal_m + eps:
        return "pass" if c_req <= geom.clearance_nominal_m + eps else "raise"
    if d_req <= geom.track_nominal_m + geom.track_stretch_max_m + eps:
        return "widen"
    return "stop"


def gamma_of(ob: ObstacleEvent, geom: RobotGeometry, cfg: TriggerConfig) -> int:
    """Eq 9: 1 when crossing needs the time-varying (widening) model, else 0."""
    return 1 if decide(ob, geom, cfg) == "widen" else 0


def _ramp(t: np.ndarray | float, t0: float, t1: float) -> np.ndarray:
    """Smooth 0 -> 1 between t0 and t1 (cosine), 0 before, 1 after."""
    t = np.asarray(t, dtype=float)
    if not np.isfinite(t0):  # a ramp that never starts (obstacle the reference never reaches)
        return np.zeros_like(t)
    x = np.clip((t - t0) / max(t1 - t0, 1e-9), 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


@dataclass
class ObstaclePlan:
    """How one obstacle is crossed: a decision and its switch times (s, in the run's clock).

    For widen/raise: the ramp up runs t_up0..t_up1, the hold t_up1..t_dn0, the ramp back t_dn0..t_dn1.
    For stop: s_stop_m is where the reference stops.
    """

    obstacle: ObstacleEvent
    decision: str
    d_target_m: float = 0.0
    raise_target_m: float = 0.0
    t_up0: float = 0.0
    t_up1: float = 0.0
    t_dn0: float = 0.0
    t_dn1: float = 0.0
    s_stop_m: float | None = None

    @property
    def active(self) -> bool:
        return self.decision in ("widen", "raise")

    def switch_times(self) -> list[float]:
        """The t_i of this plan's behaviours (eq 11)."""
        return [self.t_up0, self.t_up1, self.t_dn0, self.t_dn1] if self.active else []


@dataclass
class BehaviourPlanner:
    """Keeps one plan per obstacle id and answers d(t), body raise(t), Gamma(t) and the switch times.

    Plans are made on the reference time law: ``time_of_s(s_m) -> t_s`` gives when the reference centre
    reaches arc length s (monotone). A plan is kept once its first ramp has started.
    """

    geom: RobotGeometry
    cfg: TriggerConfig = field(default_factory=TriggerConfig)
    plans: dict[str, ObstaclePlan] = field(default_factory=dict)

    def update(self, obstacles: Sequence[ObstacleEvent], t_s: float, time_of_s) -> bool:
        """Plan newly seen obstacles (or re-plan changed ones not yet started). True if anything changed."""
        changed = False
        for ob in obstacles:
            old = self.plans.get(ob.id)
            if old is not None:
                started = old.active and t_s >= old.t_up0
                same = (
                    abs(old.obstacle.s_m - ob.s_m) <= self.cfg.replan_tol_m
                    and abs(old.obstacle.lateral_m - ob.lateral_m) <= self.cfg.replan_tol_m
                    and abs(old.obstacle.width_m - ob.width_m) <= self.cfg.replan_tol_m
                    and abs(old.obstacle.height_m - ob.height_m) <= self.cfg.replan_tol_m
                    and abs(old.obstacle.length_m - ob.length_m) <= self.cfg.replan_tol_m
                )
                if started or same:
                    continue
            self.plans[ob.id] = self._plan(ob, t_s, time_of_s)
            changed = True
        return changed

    def _plan(self, ob: ObstacleEvent, t_s: float, time_of_s) -> ObstaclePlan:
        g, c = self.geom, self.cfg
        decision = decide(ob, g, c)
        plan = ObstaclePlan(obstacle=ob, decision=decision)
        reach = g.front_reach_m
        if float(time_of_s(ob.s_m + ob.length_m + reach)) <= t_s:  # already behind the robot: ignore
            plan.decision = "passed"
            return plan
        if decision == "stop":
            plan.s_stop_m = ob.s_m - reach - c.stop_gap_m
            return plan
        if decision not in ("widen", "raise"):
            return plan
        d_target = (
            max(required_track_m(ob, g), g.track_nominal_m) if decision == "widen" else g.track_nominal_m
        )
        raise_target = max(0.0, ob.height_m + c.height_margin_m - g.clearance_nominal_m)
        ramp_s = max((d_target - g.track_nominal_m) / c.track_rate_mps, raise_target / c.raise_rate_mps, 0.2)
        t_ready = float(time_of_s(ob.s_m - reach - c.along_margin_m))
        t_clear = float(time_of_s(ob.s_m + ob.length_m + reach + c.along_margin_m))
        if t_ready - ramp_s < t_s - c.late_tolerance_s:  # seen too late to adjust in time: do not try
            plan.decision = "stop"
            plan.s_stop_m = ob.s_m - reach - c.stop_gap_m
            return plan
        t_up0 = max(t_ready - ramp_s, t_s)
        plan.d_target_m = d_target
        plan.raise_target_m = raise_target
        plan.t_up0, plan.t_up1 = t_up0, t_up0 + ramp_s
        plan.t_dn0 = max(t_clear, plan.t_up1)
        plan.t_dn1 = plan.t_dn0 + ramp_s
        return plan

    # ---- queries --------------------------------------------------------------------------------
    def track_at(self, t_s) -> np.ndarray:
        """Planned track width d(t), m (vectorised)."""
        t = np.asarray(t_s, dtype=float)
        extra = np.zeros_like(t)
        for p in self.plans.values():
            if p.decision == "widen":
                up = _ramp(t, p.t_up0, p.t_up1) - _ramp(t, p.t_dn0, p.t_dn1)
                extra = np.maximum(extra, (p.d_target_m - self.geom.track_nominal_m) * up)
        return self.geom.track_nominal_m + extra

    def raise_at(self, t_s) -> np.ndarray:
        """Planned body raise above the nominal clearance, m (vectorised)."""
        t = np.asarray(t_s, dtype=float)
        out = np.zeros_like(t)
        for p in self.plans.values():
            if p.active and p.raise_target_m > 0.0:
                up = _ramp(t, p.t_up0, p.t_up1) - _ramp(t, p.t_dn0, p.t_dn1)
                out = np.maximum(out, p.raise_target_m * up)
        return out

    def gamma_at(self, t_s: float) -> int:
        """Gamma(t) (eq 9): 1 while a track ramp (time-varying model) is running."""
        for p in self.plans.values():
            if p.decision == "widen" and (p.t_up0 <= t_s < p.t_up1 or p.t_dn0 <= t_s < p.t_dn1):
                return 1
        return 0

    def behaviour_at(self, t_s: float) -> str:
        """Name of the active behaviour alpha_i."""
        for p in self.plans.values():
            if not p.active:
                continue
            up, dn = ("widen", "restore") if p.decision == "widen" else ("raise", "lower")
            hold = "wide" if p.decision == "widen" else "raised"
            if p.t_up0 <= t_s < p.t_up1:
                return up
            if p.t_up1 <= t_s < p.t_dn0:
                return hold
            if p.t_dn0 <= t_s < p.t_dn1:
                return dn
        if self.stop_s_m() is not None:
            return "stop"
        return "track"

    def switch_times(self) -> list[float]:
        """All planned t_i, sorted."""
        return sorted(t for p in self.plans.values() for t in p.switch_times())

    def next_switch_after(self, t_s: float) -> float | None:
        """The first t_i strictly after t_s (eq 13), or None."""
        later = [t for t in self.switch_times() if t > t_s + 1e-9]
        return min(later) if later else None

    def stop_s_m(self) -> float | None:
        """Arc length where the reference must stop for an uncrossable obstacle (None: no stop)."""
        stops = [p.s_stop_m for p in self.plans.values() if p.s_stop_m is not None]
        return min(stops) if stops else None
