"""Event trigger Gamma(t) (eq 9) and the behaviour string (alpha_i, t_i) (eqs 10-11), scheduled by position.

For each perceived obstacle the trigger decides how to cross it:

=========  ==========================================================  =====
decision   condition (d_req = required track, c_req = required clearance)  Gamma
=========  ==========================================================  =====
clear      obstacle entirely outside the wheels' outer flanks at d0     0
pass       d_req <= d0 and c_req <= nominal clearance                   0
raise      d_req <= d0 and nominal < c_req <= max clearance             0
widen      d0 < d_req <= d0 + Delta d_max and c_req <= max clearance    1 while d changes
detour     cannot be straddled, but there is free room beside it        0
stop       anything else: the controller must not try to cross          0
wait       a moving obstacle (pedestrian): hold while its path crosses  0
passed     (planning) the robot is already past the obstacle            0
=========  ==========================================================  =====

d_req = 2 (|lateral| + width / 2) + wheel width + 2 lateral clearance: eq 9's d_s made concrete (the
wheels' inner flanks must clear the obstacle's edges). c_req = height + vertical margin. A widen or raise
plan is a string of behaviours: ramp (widen/raise), hold (wide/raised) while any wheel or the body is over
the obstacle, ramp back (restore/lower), each switch time t_i becoming a horizon cut (eq 13). Gamma = 1
only during the track ramps, where the prediction model is time-varying (d(t) per stage).

Scheduling is by position (docs/controller.md, "Behaviours by position"): every plan is a set of arc
lengths of the robot's centre (``s_ready``: pose complete; ``s_enter``: the front enters the obstacle's
zone, near edge - zone margin; ``s_clear``: the rear is past the far edge + along margin). Switch times are
predicted from where the robot is (``Progress``) on the reference time law and re-predicted every cycle
until they happen; the restore starts only when the robot's arc length has passed ``s_clear``. Gates turn
into stop requests (``stop_requests``): the front must not enter a zone unless the measured leg pose
(``LegState``; the planned pose when unknown) is the one the crossing needs, a detour's lateral offset is
reached, and no moving obstacle's predicted path crosses the robot's while it passes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from hil_gateway.control.types import LegState
from hil_gateway.model.params import RobotParams
from hil_gateway.model.steering import max_curvature_1pm
from hil_gateway.world.obstacles import ObstacleEvent
from hil_gateway.world.speed import SpeedConfig, travel_time_s

SMOOTHSTEP_DDY_MAX = 10.0 / math.sqrt(3.0)
"""max |sigma''| of the quintic smoothstep sigma(u) = 10 u^3 - 15 u^4 + 6 u^5 on [0, 1]."""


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
    body_width_m: float = 1.5
    kappa_max_1pm: float = 0.5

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
            body_width_m=params.width_m,
            kappa_max_1pm=max_curvature_1pm(params.leg.steer_max_rad, params.wheelbase_m, params.track_max_m),
        )

    @property
    def front_reach_m(self) -> float:
        """How far the robot reaches ahead of (and behind) its centre (wheel or body), m."""
        return max(self.wheelbase_m / 2.0 + self.wheel_radius_m, self.body_length_m / 2.0)

    @property
    def half_width_m(self) -> float:
        """Half of the robot's outer width at the nominal track (body or wheels' outer flanks), m."""
        return max(self.body_width_m / 2.0, (self.track_nominal_m + self.wheel_width_m) / 2.0)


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
        stop_gap_min_m: the smallest gap a late stop may leave (traction-limited braking), m.
        replan_tol_m: a not-yet-started plan is redone when the obstacle moves/grows by more than this.
        late_tolerance_s: an obstacle first seen so late that its adjustment would be complete more than
            this after the robot must be ready is "late": its ramp starts at once and the gate holds the
            robot before the zone until the legs are there.
        zone_margin_m: an obstacle's zone is [near edge - this, far edge + this] along the path; the robot's
            front may enter it only with the crossing pose, m (< along_margin_m: the pose is planned to be
            complete before).
        pose_tolerance_m: measured track / raise within this of the target count as the crossing pose, m.
        follow_tolerance_m: measured pose within this of the planned pose counts as following the plan
            (the gate then waits until the last braking point before holding the robot), m.
        reaction_s: time allowed for the loop to react at the last braking point of a gate, s.
        moving_speed_mps: an obstacle faster than this is moving (waited for, never straddled), m/s.
        wait_clearance_m: lateral and along clearance kept to a moving obstacle's predicted path, m.
        wait_gap_m: the robot holds with its front this far before a moving obstacle, m.
        wait_guard_s: the robot must pass a moving obstacle's crossing point this long before it enters
            the robot's corridor (or after it left), s.
        detour_clearance_m: lateral gap between the robot's side and an obstacle it passes beside, m.
        detour_ramp_min_m: shortest lateral ramp of a detour (out and back), m.
        detour_lat_accel_mps2: lateral acceleration allowed in a detour at the cruise speed, m/s^2.
        detour_kappa_fraction: fraction of the steering's largest curvature a detour may use.
        detour_tolerance_m: the robot's measured lateral offset within this of the detour's counts as
            "out", the gate condition of a detour, m.
    """

    height_margin_m: float = 0.05
    along_margin_m: float = 0.5
    track_rate_mps: float = 0.15
    raise_rate_mps: float = 0.15
    stop_gap_m: float = 1.0
    stop_gap_min_m: float = 0.1
    replan_tol_m: float = 0.05
    late_tolerance_s: float = 0.1
    zone_margin_m: float = 0.2
    pose_tolerance_m: float = 0.02
    follow_tolerance_m: float = 0.08
    reaction_s: float = 0.1
    moving_speed_mps: float = 0.05
    wait_clearance_m: float = 0.5
    wait_gap_m: float = 1.0
    wait_guard_s: float = 1.0
    detour_clearance_m: float = 0.3
    detour_ramp_min_m: float = 3.0
    detour_lat_accel_mps2: float = 0.5
    detour_kappa_fraction: float = 0.6
    detour_tolerance_m: float = 0.1


@dataclass(frozen=True)
class Progress:
    """Where the robot is on the path: the projection of its measured/estimated X, Y.

    Attributes: s_m (centre's arc length, m), lateral_m (left of the path +, m), v_mps (speed along the
    path, m/s).
    """

    s_m: float
    lateral_m: float = 0.0
    v_mps: float = 0.0


@dataclass(frozen=True)
class StopRequest:
    """The reference must stand still with the robot's centre at s_m (not beyond limit_m, the latest
    acceptable point) until the cause goes away. kind: "obstacle" | "gate" | "wait"; source: obstacle id."""

    s_m: float
    limit_m: float
    kind: str
    source: str


def required_track_m(ob: ObstacleEvent, geom: RobotGeometry) -> float:
    """Track width (wheel centre to centre) that straddles the obstacle, m (eq 9's d_s)."""
    half = abs(ob.lateral_m) + ob.width_m / 2.0
    return 2.0 * (half + geom.lateral_clearance_m) + geom.wheel_width_m


def decide(ob: ObstacleEvent, geom: RobotGeometry, cfg: TriggerConfig) -> str:
    """The straddling part of the decision table: "clear" | "pass" | "raise" | "widen" | "stop"."""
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
    with np.errstate(over="ignore"):  # a ramp at t ~ 1e300 (an obstacle far beyond the path)
        x = np.clip((t - t0) / max(t1 - t0, 1e-9), 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def _smoothstep(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic sigma(u) and its first two derivatives, u clipped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return (
        u**3 * (10.0 - 15.0 * u + 6.0 * u * u),
        30.0 * u * u * (1.0 - u) ** 2,
        60.0 * u * (1.0 - u) * (1.0 - 2.0 * u),
    )


@dataclass
class ObstaclePlan:
    """How one obstacle is crossed: a decision, its arc lengths and its switch times (run's clock, s).

    For widen/raise: the ramp up runs t_up0..t_up1, the hold t_up1..t_dn0, the ramp back t_dn0..t_dn1;
    until ``up_started`` / ``dn_started`` these are predictions, re-made every cycle from the robot's
    position. For stop: s_stop_m is where the reference stops. For detour: the reference is offset by
    offset_m between s_detour (4 arc lengths: ramp out, full offset, ramp back, back on the path).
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
    ramp_s: float = 0.0
    s_ready_m: float = math.nan
    s_enter_m: float = math.nan
    s_clear_m: float = math.nan
    up_started: bool = False
    dn_started: bool = False
    late: bool = False
    holding: bool = False
    offset_m: float = 0.0
    s_detour: tuple[float, float, float, float] = (math.nan, math.nan, math.nan, math.nan)

    @property
    def active(self) -> bool:
        return self.decision in ("widen", "raise")

    def switch_times(self) -> list[float]:
        """The t_i of this plan's behaviours (eq 11)."""
        return [self.t_up0, self.t_up1, self.t_dn0, self.t_dn1] if self.active else []


TimeOfS = Callable[[float], float]


@dataclass
class BehaviourPlanner:
    """Keeps one plan per obstacle id and answers d(t), body raise(t), Gamma(t), the switch times, the
    detour offset y(s) and the stop requests (gates).

    ``time_of_s(s_m) -> t_s`` is the reference time law's inverse (monotone; inf where the law never
    gets). With a ``Progress`` the plans are scheduled from where the robot is; without one (planning
    tests, old callers) from the reference's own timing. A widen/raise plan is kept once its first ramp
    has started; a moving obstacle's plan follows its newest event.

    Attributes:
        speed: the scenario's speed profile (travel-time predictions for moving obstacles).
        path_length_m: a detour must end before the path does.
        free_width: ``(s0, s1) -> (left, right)`` free width beside the path (None: unknown), m.
    """

    geom: RobotGeometry
    cfg: TriggerConfig = field(default_factory=TriggerConfig)
    plans: dict[str, ObstaclePlan] = field(default_factory=dict)
    speed: SpeedConfig = field(default_factory=SpeedConfig)
    path_length_m: float = math.inf
    free_width: Callable[[float, float], tuple[float | None, float | None]] | None = None
    holds: dict[str, str] = field(default_factory=dict)

    # ---- planning -------------------------------------------------------------------------------
    def update(
        self,
        obstacles: Sequence[ObstacleEvent],
        t_s: float,
        time_of_s: TimeOfS,
        progress: Progress | None = None,
    ) -> bool:
        """Plan newly seen obstacles (or re-plan changed ones not yet started), then re-schedule every
        plan (``schedule``). True if a plan was made or replaced."""
        changed = False
        for ob in obstacles:
            old = self.plans.get(ob.id)
            moving = ob.moving_speed_mps > self.cfg.moving_speed_mps
            if old is not None:
                if old.decision == "wait" and moving:
                    old.obstacle = ob  # a moving obstacle's plan follows its newest prediction
                    continue
                tol = self.cfg.replan_tol_m
                started = (old.active and old.up_started) or (
                    old.decision == "detour" and progress is not None and progress.s_m >= old.s_detour[0]
                )
                same = not moving and all(
                    abs(getattr(old.obstacle, k) - getattr(ob, k)) <= tol
                    for k in ("s_m", "lateral_m", "width_m", "height_m", "length_m")
                )
                if started or same:
                    continue
            self.plans[ob.id] = self._plan(ob, t_s, time_of_s, progress)
            changed = True
        self.schedule(t_s, time_of_s, progress)
        return changed

    def _eta(self, s_m: float, t_s: float, time_of_s: TimeOfS, progress: Progress | None) -> float:
        """When the robot's centre is predicted at arc length s_m, s (inf: not on the current law).

        Without progress: the reference's time. With it: now + the law's time from the robot's arc
        length to s_m (a robot lagging its reference gets there later than the reference).
        """
        if not math.isfinite(s_m):
            return math.inf
        if progress is None:
            return float(time_of_s(s_m))
        if s_m <= progress.s_m:
            return t_s
        t_s_m, t_robot = float(time_of_s(s_m)), float(time_of_s(progress.s_m))
        if not (math.isfinite(t_s_m) and math.isfinite(t_robot)):
            return math.inf
        return t_s + max(t_s_m - t_robot, 0.0)

    def _passed(self, ob: ObstacleEvent, t_s: float, time_of_s: TimeOfS, progress: Progress | None) -> bool:
        """The robot's rear is past the obstacle's far edge."""
        far = ob.s_m + ob.length_m + self.geom.front_reach_m
        if progress is not None:
            return progress.s_m >= far
        return float(time_of_s(far)) <= t_s

    def _plan(
        self, ob: ObstacleEvent, t_s: float, time_of_s: TimeOfS, progress: Progress | None
    ) -> ObstaclePlan:
        g, c = self.geom, self.cfg
        reach = g.front_reach_m
        if ob.moving_speed_mps > c.moving_speed_mps:
            return ObstaclePlan(obstacle=ob, decision="wait")
        decision = decide(ob, g, c)
        plan = ObstaclePlan(obstacle=ob, decision=decision)
        if self._passed(ob, t_s, time_of_s, progress):  # already behind the robot: ignore
            plan.decision = "passed"
            return plan
        if decision == "stop":
            if self._plan_detour(plan, progress):
                return plan
            plan.s_stop_m = ob.s_m - reach - c.stop_gap_m
            return plan
        if decision not in ("widen", "raise"):
            return plan
        plan.d_target_m = (
            max(required_track_m(ob, g), g.track_nominal_m) if decision == "widen" else g.track_nominal_m
        )
        plan.raise_target_m = max(0.0, ob.height_m + c.height_margin_m - g.clearance_nominal_m)
        plan.ramp_s = max(
            (plan.d_target_m - g.track_nominal_m) / c.track_rate_mps,
            plan.raise_target_m / c.raise_rate_mps,
            0.2,
        )
        plan.s_ready_m = ob.s_m - reach - c.along_margin_m
        plan.s_enter_m = ob.s_m - reach - c.zone_margin_m
        plan.s_clear_m = ob.s_m + ob.length_m + reach + c.along_margin_m
        t_ready = self._eta(plan.s_ready_m, t_s, time_of_s, progress)
        plan.late = t_ready - plan.ramp_s < t_s - c.late_tolerance_s
        return plan

    def _plan_detour(self, plan: ObstaclePlan, progress: Progress | None) -> bool:
        """Make ``plan`` a detour if there is room beside the obstacle (module docstring); True if so."""
        if self.free_width is None:
            return False
        g, c, ob = self.geom, self.cfg, plan.obstacle
        reach, half = g.front_reach_m, g.half_width_m
        v = max(self.speed.cruise_mps, progress.v_mps if progress is not None else 0.0, 0.1)
        s1 = ob.s_m - c.along_margin_m - reach
        s2 = ob.s_m + ob.length_m + c.along_margin_m + reach
        left_y = ob.lateral_m + ob.width_m / 2.0 + half + c.detour_clearance_m
        right_y = ob.lateral_m - ob.width_m / 2.0 - half - c.detour_clearance_m
        kappa_lim = min(c.detour_kappa_fraction * g.kappa_max_1pm, c.detour_lat_accel_mps2 / v**2)
        best = None
        for y in (left_y, right_y):
            ramp = max(c.detour_ramp_min_m, math.sqrt(SMOOTHSTEP_DDY_MAX * abs(y) / kappa_lim))
            s0, s3 = s1 - ramp, s2 + ramp
            if progress is not None and s0 < progress.s_m + v * c.reaction_s:
                # seen late: a shorter ramp out, down to the steering's curvature limit
                s0 = progress.s_m + v * c.reaction_s
                k_short = min(0.9 * g.kappa_max_1pm, 2.0 * c.detour_lat_accel_mps2 / v**2)
                if s1 - s0 < math.sqrt(SMOOTHSTEP_DDY_MAX * abs(y) / k_short):
                    continue
            if s3 > self.path_length_m:
                continue
            free_left, free_right = self.free_width(s0, s3)
            room = free_left if y > 0 else free_right
            if room is None or abs(y) + half > room + 1e-9:
                continue
            if best is None or abs(y) < abs(best[0]):
                best = (y, (s0, s1, s2, s3))
        if best is None:
            return False
        plan.decision = "detour"
        plan.offset_m, plan.s_detour = best
        plan.s_enter_m = ob.s_m - reach - c.zone_margin_m
        plan.s_clear_m = s2
        return True

    def schedule(self, t_s: float, time_of_s: TimeOfS, progress: Progress | None = None) -> None:
        """Re-predict the switch times not yet reached; latch the ramp up when its predicted start has
        come and the restore when the robot (its arc length; without progress: the reference) is past
        ``s_clear``."""
        for p in self.plans.values():
            if not p.active:
                continue
            if not p.up_started:
                est = self._eta(p.s_ready_m, t_s, time_of_s, progress) - p.ramp_s
                if p.late:
                    est = t_s
                p.t_up0 = max(est, t_s) if math.isfinite(est) else math.inf
                p.up_started = p.t_up0 <= t_s + 1e-9
                p.t_up1 = p.t_up0 + p.ramp_s
            if not p.dn_started:
                if progress is not None:
                    cleared = progress.s_m >= p.s_clear_m
                else:
                    cleared = float(time_of_s(p.s_clear_m)) <= t_s
                if cleared and p.up_started:
                    p.t_dn0 = max(t_s, p.t_up1)
                    p.dn_started = True
                else:
                    est = self._eta(p.s_clear_m, t_s, time_of_s, progress)
                    floor = t_s + 1e-3 if progress is not None else -math.inf
                    p.t_dn0 = max(est, p.t_up1, floor)
                p.t_dn1 = p.t_dn0 + p.ramp_s

    # ---- gates ----------------------------------------------------------------------------------
    def _legs_ready(self, p: ObstaclePlan, track_m: float, raise_m: float) -> bool:
        tol = self.cfg.pose_tolerance_m
        return track_m >= p.d_target_m - tol and raise_m >= p.raise_target_m - tol

    def stop_requests(
        self,
        t_s: float,
        progress: Progress,
        legs: LegState | None = None,
        brake_m: float = 0.0,
        time_of_s: TimeOfS | None = None,
    ) -> list[StopRequest]:
        """Where the reference must hold now (uncrossable obstacles, gates, moving obstacles).

        ``legs``: the measured leg pose (None: the planned pose). ``brake_m``: the distance the robot
        needs to stop from its speed with the hardest allowed braking (a gate whose legs follow their
        plan waits until this last braking point). ``time_of_s``: the law, for "legs in time" checks.
        """
        out: list[StopRequest] = []
        self.holds = {}
        c, reach = self.cfg, self.geom.front_reach_m
        planned = LegState(float(self.track_at(t_s)), float(self.raise_at(t_s)))
        meas = legs if legs is not None else planned
        last_point = progress.s_m + brake_m + max(progress.v_mps, 0.0) * c.reaction_s
        for pid, p in self.plans.items():
            ob = p.obstacle
            if p.decision == "stop" and p.s_stop_m is not None:
                out.append(StopRequest(p.s_stop_m, ob.s_m - reach - c.stop_gap_min_m, "obstacle", pid))
                continue
            if p.decision == "wait":
                req = self._wait_request(pid, p, t_s, progress)
                p.holding = req is not None
                if req is not None:
                    out.append(req)
                continue
            if not (p.active or p.decision == "detour"):
                continue
            # entered with the pose (or gone past): no gate; a robot held at the gate stays held even if
            # it stopped a little beyond s_enter
            past = progress.s_m - reach >= ob.s_m + ob.length_m
            if past or (progress.s_m >= p.s_enter_m and not p.holding):
                p.holding = False
                continue
            if p.active:
                ready = self._legs_ready(p, meas.track_m, meas.body_raise_m)
                following = (
                    abs(meas.track_m - planned.track_m) <= c.follow_tolerance_m
                    and abs(meas.body_raise_m - planned.body_raise_m) <= c.follow_tolerance_m
                )
                if time_of_s is not None:
                    following = following and self._eta(p.s_enter_m, t_s, time_of_s, progress) >= p.t_up1
            else:  # detour: the robot's measured lateral offset must be the detour's
                ready = (
                    progress.lateral_m >= p.offset_m - c.detour_tolerance_m
                    if p.offset_m > 0
                    else progress.lateral_m <= p.offset_m + c.detour_tolerance_m
                )
                following = True
            if ready:
                p.holding = False
                continue
            if not p.holding and following and last_point < p.s_enter_m:
                continue  # still time to wait for it
            p.holding = True
            out.append(StopRequest(p.s_enter_m, p.s_enter_m, "gate", pid))
            self.holds[pid] = "hold"
        return out

    def _wait_request(self, pid: str, p: ObstaclePlan, t_s: float, progress: Progress) -> StopRequest | None:
        """Hold before a moving obstacle while its predicted path crosses the robot's corridor during the
        time the robot needs to pass it (constant-velocity prediction from its newest event)."""
        c, g, ob = self.cfg, self.geom, p.obstacle
        reach = g.front_reach_m
        s_o, y_o = ob.predicted(t_s)
        corridor = g.half_width_m + c.wait_clearance_m + ob.width_m / 2.0
        vl = ob.vel_lateral_mps
        if abs(vl) < 1e-6:
            if abs(y_o) > corridor:
                return None
            t_in, t_out = -math.inf, math.inf
        else:
            a, b = t_s + (-corridor - y_o) / vl, t_s + (corridor - y_o) / vl
            t_in, t_out = min(a, b), max(a, b)
        guard = c.wait_guard_s * (2.0 if p.holding else 1.0)
        if t_out + guard < t_s:
            return None  # it has crossed and is leaving the corridor
        v = progress.v_mps
        far = s_o + ob.length_m + c.wait_clearance_m + reach
        t_b = t_s + travel_time_s(far - progress.s_m, v, self.speed)
        drift = ob.vel_s_mps * (t_b - t_s)
        s_lo, s_hi = s_o + min(drift, 0.0), s_o + ob.length_m + max(drift, 0.0)
        if progress.s_m - reach > s_hi + c.wait_clearance_m:
            return None  # the robot is past it
        t_a = t_s + travel_time_s(s_lo - c.wait_clearance_m - reach - progress.s_m, v, self.speed)
        t_b = t_s + travel_time_s(s_hi + c.wait_clearance_m + reach - progress.s_m, v, self.speed)
        if t_a - guard > t_out or t_b + guard < t_in:
            return None  # the robot passes before it comes or after it has gone
        self.holds[pid] = "wait"
        return StopRequest(s_lo - reach - c.wait_gap_m, s_lo - reach - c.stop_gap_min_m, "wait", pid)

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

    def lateral_offset(self, s_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Detour offset of the reference at arc lengths s_m: (y m, dy/ds, d2y/ds2 1/m), left +."""
        s = np.asarray(s_m, dtype=float)
        y, dy, ddy = np.zeros_like(s), np.zeros_like(s), np.zeros_like(s)
        for p in self.plans.values():
            if p.decision != "detour":
                continue
            s0, s1, s2, s3 = p.s_detour
            h = p.offset_m
            out_, d_out, dd_out = _smoothstep((s - s0) / (s1 - s0))
            back, d_back, dd_back = _smoothstep((s - s2) / (s3 - s2))
            rising, falling = s < s1, s >= s2
            y += h * np.where(rising, out_, np.where(falling, 1.0 - back, 1.0))
            dy += h * np.where(rising, d_out / (s1 - s0), np.where(falling, -d_back / (s3 - s2), 0.0))
            ddy += h * np.where(
                rising, dd_out / (s1 - s0) ** 2, np.where(falling, -dd_back / (s3 - s2) ** 2, 0.0)
            )
        return y, dy, ddy

    def gamma_at(self, t_s: float) -> int:
        """Gamma(t) (eq 9): 1 while a track ramp (time-varying model) is running."""
        for p in self.plans.values():
            if p.decision == "widen" and (p.t_up0 <= t_s < p.t_up1 or p.t_dn0 <= t_s < p.t_dn1):
                return 1
        return 0

    def behaviour_at(self, t_s: float, s_m: float | None = None) -> str:
        """Name of the active behaviour alpha_i (s_m: the reference's arc length, for detours)."""
        if self.holds:
            return "wait" if "wait" in self.holds.values() else "hold"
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
        if s_m is not None:
            for p in self.plans.values():
                if p.decision == "detour" and p.s_detour[0] <= s_m < p.s_detour[3]:
                    return "detour"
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
