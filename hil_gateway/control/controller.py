"""The event-based MPC controller: one ``step`` per control cycle (used by ``sim`` and the service).

Per cycle: validate the state, project it onto the path (where the robot is), update the event trigger
and behaviours from the perceived obstacles (eqs 9-11) on the robot's arc length, gate them on the
measured leg pose, keep the time law consistent with the robot (lag monitor, re-timing, stops: see
``control.reference``), build the reference over the horizon (x*, curvature -> Ackermann steering,
eqs 1-2, planned track d(t), detour offset), cut the horizon at the next switch time (eq 13), solve the
MPC (eqs 12-15), and return the first input. A failed or late solve, or a bad state, yields the shifted
previous solution with ``solver_ok = False`` - never no command. ``reset`` re-aligns the mission from
the measured state (cold start, resume).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hil_gateway.control.behaviours import BehaviourPlanner, Progress, RobotGeometry, TriggerConfig
from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.mpc import PredictionModel, SolveResult, StageData, block_index
from hil_gateway.control.reference import (
    ReferenceConfig,
    ReferenceManager,
    ReferenceStatus,
    offset_reference,
)
from hil_gateway.control.solvers import make_solver
from hil_gateway.control.types import ControlCommand, LegState
from hil_gateway.model.dynamics import N_U, N_X
from hil_gateway.model.params import RobotParams
from hil_gateway.model.steering import max_curvature_1pm
from hil_gateway.model.tire import burckhardt_mu
from hil_gateway.world.obstacles import ObstacleEvent
from hil_gateway.world.scenario import Scenario
from hil_gateway.world.speed import TimeLaw


def ackermann_angles_vec(kappa_1pm: np.ndarray, wheelbase_m: float, track_m: np.ndarray) -> np.ndarray:
    """Eqs 1-2 (sign-corrected, same formulas as model.steering.ackermann_angles) for arrays: (n, 4) rad.

    kappa_1pm is the signed curvature C_d K (left positive).
    """
    k = np.asarray(kappa_1pm, dtype=float)
    d = np.asarray(track_m, dtype=float)
    left = np.arctan(wheelbase_m * k / (2.0 - d * k))
    right = np.arctan(wheelbase_m * k / (2.0 + d * k))
    return np.stack([left, -left, right, -right], axis=-1)


def traction_torque_limit_nm(params: RobotParams, surface: str) -> float:
    """Motor torque, N m, at which one wheel carrying a quarter of the weight reaches the peak friction
    of the Burckhardt curve (eq 7) on ``surface``: mu_max m g / 4 * R / k_i (eq 5, k_i = ratio x eff)."""
    c = params.surfaces[surface]
    s_peak = params.slip_cap
    if c.c3 > 0.0 and c.c1 * c.c2 > c.c3:
        s_peak = min(math.log(c.c1 * c.c2 / c.c3) / c.c2, params.slip_cap)
    mu_max = float(burckhardt_mu(s_peak, c))
    k = params.gear_ratio * params.gear_efficiency
    return mu_max * params.mass_kg * params.gravity_mps2 / 4.0 * params.wheel_radius_m / k


def traction_decel_mps2(params: RobotParams, surface: str, u_max_nm: float) -> float:
    """Deceleration the four wheels can give with motor torque u_max_nm, bounded by the tire's peak
    friction on ``surface`` (the torque of traction_torque_limit_nm): 4 k_i u / (R m), m/s^2."""
    u = min(abs(u_max_nm), traction_torque_limit_nm(params, surface))
    k = params.gear_ratio * params.gear_efficiency
    return 4.0 * k * u / (params.wheel_radius_m * params.mass_kg)


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class ControllerStats:
    """Counters of one controller instance (reported by sim and the service)."""

    cycles: int = 0
    fallbacks: int = 0
    bad_state: int = 0
    bad_obstacle: int = 0
    solver_failures: int = 0
    timeouts: int = 0
    stale_state: int = 0
    zero_torque: int = 0
    retimes: int = 0
    lag_exceeded: int = 0
    max_lag_m: float = 0.0
    stop_overruns: int = 0
    resets: int = 0
    last_status: str = ""
    statuses: dict = field(default_factory=dict)
    safeguard: dict = field(default_factory=dict)


class EventMpcController:
    """Event-based MPC of the paper (section 3); ``step(t_s, x, obstacles, legs) -> ControlCommand``."""

    def __init__(
        self,
        config: ControllerConfig,
        params: RobotParams,
        scenario: Scenario,
        trigger: TriggerConfig | None = None,
        reference: ReferenceConfig | None = None,
    ):
        config.validate()
        if config.traction_factor is not None:  # no torque the tires cannot transmit (wheel spin)
            u_tr = config.traction_factor * traction_torque_limit_nm(params, scenario.surface)
            config = dataclasses.replace(
                config, u_min_nm=max(config.u_min_nm, -u_tr), u_max_nm=min(config.u_max_nm, u_tr)
            )
        self.cfg = config
        self.params = params
        self.scenario = scenario
        self.geom = RobotGeometry.from_params(params)
        self.planner = BehaviourPlanner(
            self.geom,
            trigger or TriggerConfig(),
            speed=scenario.speed,
            path_length_m=scenario.path.length_m,
            free_width=scenario.path.free_width,
        )
        self.model = PredictionModel(params, scenario.surface, config)
        self.solver = make_solver(self.model, config)
        ref_cfg = reference or ReferenceConfig()
        a_hard = ref_cfg.hard_decel_fraction * traction_decel_mps2(params, scenario.surface, config.u_max_nm)
        self.ref = ReferenceManager(
            scenario.path, scenario.speed, scenario.time_law, a_hard, ref_cfg, scenario.speed.stop_at_end
        )
        self.stats = ControllerStats()
        self.kappa_max = 0.95 * max_curvature_1pm(
            params.leg.steer_max_rad, params.wheelbase_m, params.track_max_m
        )
        self._U: np.ndarray | None = None
        self._X: np.ndarray | None = None
        self._idx = block_index(config)
        self._last_u = np.zeros(N_U)
        self._last_x: np.ndarray | None = None
        self._fallback_run = 0  # consecutive fallback cycles
        self._repeats = 0  # consecutive cycles with a bit-identical state
        self._progress: Progress | None = None  # where the robot was at the last good state
        self._aligned = False  # the law has been aligned with a measured state (reset)
        self._integral_m = (0.0, 0.0)  # integrated path-frame error [along, lateral], m s
        k = (
            config.integral_gain_along_1ps,
            config.integral_gain_lateral_1ps,
            config.integral_gain_heading_radpms,
        )
        self._integral_on = max(*k, config.heading_gain_radpm, config.integral_grade_radpms) > 0.0
        lim_lat = config.integral_limit_m / k[1] if k[1] > 0.0 else math.inf
        if k[2] > 0.0:
            lim_lat = min(lim_lat, config.integral_limit_rad / k[2])
        lim_al = config.integral_limit_m / k[0] if k[0] > 0.0 else math.inf
        if config.integral_grade_radpms > 0.0:
            lim_al = min(lim_al, config.integral_grade_limit_rad / config.integral_grade_radpms)
        self._integral_lim = (lim_al, lim_lat)
        self._lat_filt = 0.0  # low-passed lateral error, m
        self._t = 0.0

    # ---- reference ------------------------------------------------------------------------------
    @property
    def law(self) -> TimeLaw:
        """The current time law s*(t) (control.reference.ReferenceManager keeps it)."""
        return self.ref.law

    def time_of_s(self, s_m: float) -> float:
        """When the current time law reaches arc length s_m, s (inf if it never does)."""
        return self.ref.law.time_of_s(s_m)

    def horizon(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times (N+1,), x_ref (N+1, 3), p (N, 6)) over the prediction horizon from t_s."""
        N, h = self.cfg.np_steps, self.cfg.dt_s
        tk = t_s + h * np.arange(N + 1)
        s = self.law.s_at(tk)
        x_ref, kappa = offset_reference(self.scenario.path, s, *self.planner.lateral_offset(s))
        kappa = np.clip(kappa, -self.kappa_max, self.kappa_max)
        d = self.planner.track_at(tk)
        p = np.zeros((N, 6))
        p[:, :4] = ackermann_angles_vec(kappa[:N], self.params.wheelbase_m, d[:N])
        p[:, 4] = d[:N]
        return tk, x_ref, p

    def horizon_steps(self, t_s: float) -> int:
        """N_eff: the horizon cut at the next switch time t_i (eq 13), floored at min_horizon_steps."""
        N = self.cfg.np_steps
        if not self.cfg.horizon_cut:
            return N
        t_i = self.planner.next_switch_after(t_s)
        if t_i is None or t_i > t_s + N * self.cfg.dt_s:
            return N
        n = int(math.ceil((t_i - t_s) / self.cfg.dt_s - 1e-9))
        return int(min(N, max(self.cfg.min_horizon_steps, n)))

    # ---- one cycle ------------------------------------------------------------------------------
    def _valid_obstacles(self, obstacles: Sequence[ObstacleEvent] | None) -> list[ObstacleEvent]:
        """The well-formed obstacles (finite numbers, positive extents, str id); the rest are counted.

        The optional velocities (vel_s_mps, vel_lateral_mps) default to 0 when an object has none.
        """
        good = []
        names = ("s_m", "lateral_m", "width_m", "height_m", "length_m", "stamp_s")
        for ob in obstacles or ():
            vals = tuple(getattr(ob, k, None) for k in names)
            vel = tuple(getattr(ob, k, 0.0) for k in ("vel_s_mps", "vel_lateral_mps"))
            if (
                isinstance(getattr(ob, "id", None), str)
                and all(
                    isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                    for v in vals + vel
                )
                and min(vals[2:5]) > 0
            ):
                if not isinstance(ob, ObstacleEvent):
                    ob = ObstacleEvent(
                        ob.id,
                        *(float(v) for v in vals[5:] + vals[:5]),
                        str(getattr(ob, "kind", "unknown")),
                        *vel,
                    )
                good.append(ob)
            else:
                self.stats.bad_obstacle += 1
        return good

    def _is_stale(self, x: np.ndarray) -> bool:
        """True if x came unchanged stale_repeats times in a row while the robot moves (frozen estimate)."""
        same = self._last_x is not None and np.array_equal(self._last_x, x)
        self._repeats = self._repeats + 1 if same else 0
        self._last_x = x.copy()
        rim = np.max(np.abs(x[6:10])) * self.params.wheel_radius_m
        moving = max(math.hypot(x[3], x[4]), rim) > self.cfg.stale_speed_mps
        return bool(self._repeats >= self.cfg.stale_repeats and moving)

    def _state_ok(self, x: np.ndarray) -> bool:
        return x.shape == (N_X,) and bool(np.all(np.isfinite(x)))

    def reset(self, t_s: float, x: np.ndarray) -> None:
        """Re-align the mission from the measured state x (10,) at t_s (cold start, resume after a stop).

        The time law restarts at the robot's arc length and speed along the path (ramping to the
        scenario's speed with its acceleration), the warm start is cleared (the next solve starts cold),
        and the behaviour plans are re-scheduled on the new timing. A bad x only clears the warm start.
        """
        self.stats.resets += 1
        self._align(t_s, np.asarray(x, dtype=float).reshape(-1))

    def warm_up(self, x0: np.ndarray) -> float:
        """Solve the problem at mission time 0 from ``x0`` (10,) once, as a cold start does, and forget the
        result; returns the time it took, s. The first step of a fresh process pays for first calls (the
        compiled code's pages, the QP solver's set-up, the solver's caches, fresh memory): on the host
        about twice a cold step, in User-Mode Linux 40 ms where a step takes 3 ms, and at SCHED_FIFO that
        starves whatever shares the CPU. Done before the control loop (``service.runner``), that cost is
        paid outside it. Nothing the next step reads changes but those caches (the solver is reset). A
        non-finite ``x0`` does nothing."""
        t_start = time.perf_counter()
        x = np.asarray(x0, dtype=float).reshape(-1)
        if not self._state_ok(x):
            return 0.0
        _tk, x_ref, p = self.horizon(0.0)
        data = StageData(x0=x, x_ref=x_ref, p=p, n_eff=self.horizon_steps(0.0))
        Ubar, Xbar = self._initial_guess(x, p)
        self.solver.solve(data, Ubar, Xbar, iterations=self.cfg.startup_iterations)
        self.solver.reset()  # whatever the solve left (its safeguard's cost history) is forgotten
        return time.perf_counter() - t_start

    def _align(self, t_s: float, x: np.ndarray) -> None:
        self._U = self._X = None
        self._integral_m = (0.0, 0.0)  # a resume starts the integral action afresh
        self._lat_filt = 0.0
        self._fallback_run = 0
        self._repeats = 0
        self._last_x = None
        if not self._state_ok(x):
            return
        self.ref._s_hint = None  # the robot may be anywhere: a global projection
        prog = self.ref.progress(x)
        self._progress = prog
        self.ref.reset(t_s, prog, self.planner.stop_requests(t_s, prog, None, 0.0))
        self.planner.schedule(t_s, self.time_of_s, prog)
        self._aligned = True

    def _reference(
        self,
        t_s: float,
        x: np.ndarray,
        obstacles: Sequence[ObstacleEvent] | None,
        legs: LegState | None,
    ) -> ReferenceStatus:
        """Behaviours and time law of this cycle from where the robot is (before the horizon is built)."""
        good = self._state_ok(x)
        if good and not self._aligned:
            self._align(t_s, x)  # first good state: cold start from it
        prog = self.ref.progress(x) if good else self._progress
        if legs is not None and not (
            isinstance(legs, LegState) and math.isfinite(legs.track_m) and math.isfinite(legs.body_raise_m)
        ):
            legs = None  # unusable leg poses: planned pose
        planner = self.planner
        planner.update(self._valid_obstacles(obstacles), t_s, self.time_of_s, prog)
        if prog is None:  # no good state yet: the reference's own timing
            st = self.ref.update(t_s, None, [], 0.0)
            return st
        brake = self.ref.brake_distance_m(prog.v_mps)
        requests = planner.stop_requests(t_s, prog, legs, brake, self.time_of_s)
        speed = math.hypot(x[3], x[4]) if good else abs(prog.v_mps)
        st = self.ref.update(t_s, prog if good else None, requests, speed)
        if st.rebuilt:
            planner.schedule(t_s, self.time_of_s, prog)
        self._progress = prog
        self.stats.retimes = self.ref.retimes
        self.stats.lag_exceeded = self.ref.lag_exceeded
        self.stats.max_lag_m = self.ref.max_lag_m
        self.stats.stop_overruns = self.ref.overruns
        return st

    def _initial_guess(
        self, x0: np.ndarray, p: np.ndarray, u_hold: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cold-start guess: ``u_hold`` (default zero torque, clipped to the bounds) held over the horizon
        and the states of its rollout from x0."""
        u = np.zeros(N_U) if u_hold is None else np.asarray(u_hold, float)
        u0 = np.tile(np.clip(u, self.cfg.u_min_nm, self.cfg.u_max_nm), (self.cfg.nc_steps, 1))
        X = self.model.rollout(x0, u0, p)
        return u0, X

    def _integral_reference(self, x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
        """The MPC's target: x_ref corrected by the integral action (offset-free tracking).

        The path-frame error of the measured pose, e = [along, lateral] (m), is integrated while it is
        below ``integral_freeze_m``, the reference moves and the previous cycle was not a fallback. The
        target poses over the whole horizon move by -k_along int e_along along the path (slope, friction
        change, drive lag), and the target heading by -(k_p e_lat,filtered + k_i int e_lat) (steering bias,
        side slope): a cross-track correction with integral action, since with the steering set by the
        reference the lateral position is corrected only through the heading. A constant disturbance
        then leaves no steady position error (docs/controller.md "Offset-free tracking").
        """
        cfg = self.cfg
        if not self._integral_on:
            return x_ref
        c, s = math.cos(x_ref[0, 2]), math.sin(x_ref[0, 2])
        ex, ey = float(x[0] - x_ref[0, 0]), float(x[1] - x_ref[0, 1])
        e_al, e_lat = c * ex + s * ey, -s * ex + c * ey
        lim_al, lim_lat = self._integral_lim
        v_ref = float(self.law.v_at(self._t))
        moving = v_ref > cfg.integral_min_speed_mps
        if max(abs(e_al), abs(e_lat)) < cfg.integral_freeze_m and self._fallback_run == 0 and moving:
            i_al = min(max(self._integral_m[0] + cfg.dt_s * e_al, -lim_al), lim_al)
            i_lat = min(max(self._integral_m[1] + cfg.dt_s * e_lat, -lim_lat), lim_lat)
            self._integral_m = (i_al, i_lat)
        a = min(1.0, cfg.dt_s / max(cfg.lateral_filter_s, 1e-9))
        e_lat_c = min(max(e_lat, -cfg.heading_error_max_m), cfg.heading_error_max_m)
        self._lat_filt += a * (e_lat_c - self._lat_filt)
        sh_al = -cfg.integral_gain_along_1ps * self._integral_m[0]
        sh_lat = -cfg.integral_gain_lateral_1ps * self._integral_m[1]
        dpsi = (
            cfg.heading_gain_radpm * self._lat_filt + cfg.integral_gain_heading_radpms * self._integral_m[1]
        ) * min(1.0, max(v_ref, 0.0) / max(cfg.heading_fade_speed_mps, 1e-9))
        out = x_ref.copy()
        if sh_al != 0.0 or sh_lat != 0.0:
            cs, sn = np.cos(x_ref[:, 2]), np.sin(x_ref[:, 2])
            out[:, 0] += cs * sh_al - sn * sh_lat
            out[:, 1] += sn * sh_al + cs * sh_lat
        out[:, 2] -= min(max(dpsi, -cfg.integral_limit_rad), cfg.integral_limit_rad)
        return out

    def _grade_estimate(self) -> float:
        """Equivalent grade of the longitudinal disturbance, rad: -k_g int e_along, clamped (a robot that
        lags behind (e_along < 0) is held back by a load the model does not see: a slope, rolling
        resistance, a drive's torque error); the prediction model applies it as its grade parameter."""
        g = -self.cfg.integral_grade_radpms * self._integral_m[0]
        return min(max(g, -self.cfg.integral_grade_limit_rad), self.cfg.integral_grade_limit_rad)

    def _count(self, counts: dict) -> None:
        for k, v in counts.items():
            self.stats.safeguard[k] = self.stats.safeguard.get(k, 0) + v

    def _solve(self, data: StageData) -> SolveResult:
        """RTI (or IPOPT) from the warm start; a diverging plan re-initialises once from a safe guess (the
        last applied torque held, rolled out from the measured state) with the start-up iterations."""
        first = self._U is None
        if first:
            Ubar, Xbar = self._initial_guess(data.x0, data.p)
            self.solver.reset()
        else:
            Ubar, Xbar = self._U, self._X
        iters = self.cfg.startup_iterations if first else self.cfg.rti_iterations
        res = self.solver.solve(data, Ubar, Xbar, iterations=iters)
        self._count(res.info.get("safeguard", {}))
        if not res.ok and res.status.startswith("diverging plan") and self.cfg.reinit_on_divergence:
            self._count({"reinit": 1})
            self.solver.reset()
            Ubar, Xbar = self._initial_guess(data.x0, data.p, self._last_u if not first else None)
            res2 = self.solver.solve(data, Ubar, Xbar, iterations=self.cfg.startup_iterations)
            self._count(res2.info.get("safeguard", {}))
            if res2.ok:
                res2.status = f"ok (re-initialised after {res.status})"
                return res2
            self._count({"reinit_failed": 1})
            res2.status = f"{res.status}; re-initialisation failed: {res2.status}"
            return res2
        return res

    def step(
        self,
        t_s: float,
        x: np.ndarray,
        obstacles: Sequence[ObstacleEvent] = (),
        legs: LegState | None = None,
    ) -> ControlCommand:
        """One control cycle at time t_s (s) with measured state x (10,), see the module docstring.

        ``legs``: the measured leg pose (track, body raise); None: the planned pose is assumed.
        """
        t_start = time.perf_counter()
        self.stats.cycles += 1
        x = np.asarray(x, dtype=float).reshape(-1)
        planner = self.planner
        ref_status = self._reference(t_s, x, obstacles, legs)
        tk, x_ref, p = self.horizon(t_s)
        n_eff = self.horizon_steps(t_s)
        gamma = planner.gamma_at(t_s)
        behaviour = planner.behaviour_at(t_s, float(self.law.s_at(t_s)))
        status = ""
        ok = False
        iterations = 0
        if x.shape != (N_X,) or not np.all(np.isfinite(x)):
            self.stats.bad_state += 1
            status = "bad state (non-finite or wrong shape)"
            x_use = None
        elif self.cfg.stale_repeats > 0 and self._is_stale(x):
            self.stats.bad_state += 1
            self.stats.stale_state += 1
            status = "bad state (stale: identical to the previous cycle's while moving)"
            x_use = None
        else:
            x_use = x.copy()
            # unwrap the measured yaw next to the reference (INS yaw is wrapped)
            x_use[2] = x_ref[0, 2] + wrap_angle(x_use[2] - x_ref[0, 2])
        res: SolveResult | None = None
        if x_use is not None:
            u_prev = self._last_u if self.stats.cycles > 1 else None  # the torque applied last cycle
            self._t = t_s
            x_target = self._integral_reference(x_use, x_ref)
            p_mpc = p
            if self.cfg.integral_grade_radpms > 0.0:  # the along-track integral as a longitudinal load
                p_mpc = p.copy()
                p_mpc[:, 5] = self._grade_estimate()
            band = self.cfg.slip_band_mps(math.hypot(x_use[3], x_use[4]))
            data = StageData(
                x0=x_use, x_ref=x_target, p=p_mpc, n_eff=n_eff, u_prev=u_prev, slip_band_mps=band
            )
            try:
                res = self._solve(data)
                ok, status, iterations = res.ok, res.status, res.iterations
            except Exception as e:  # the control loop must get a command whatever happens
                res, ok, status = None, False, f"solver exception: {type(e).__name__}: {e}"
            if not ok:
                self.stats.solver_failures += 1
        solve_s = time.perf_counter() - t_start
        if ok and self.cfg.timeout_s is not None and solve_s > self.cfg.timeout_s:
            ok = False
            status = f"time-out ({solve_s * 1e3:.2f} ms > {self.cfg.timeout_s * 1e3:.2f} ms)"
            self.stats.timeouts += 1
        if ok and res is not None:
            U, X = res.U, res.X
            u_cmd = U[0].copy()
            self._fallback_run = 0
        else:
            self.stats.fallbacks += 1
            self._fallback_run += 1
            if self._U is not None and self._fallback_run <= self.cfg.nc_steps:
                U, X = self._U, self._X
                u_cmd = U[0].copy()
            else:  # no previous solution, or its Nc planned inputs are used up: zero torque
                if self._U is not None:
                    status += "; previous plan used up: zero torque"
                self.stats.zero_torque += 1
                U = X = None  # the next good state starts cold (rollout guess, startup iterations)
                u_cmd = np.zeros(N_U)
        # shift for the next cycle's warm start
        self._U = None if U is None else np.vstack([U[1:], U[-1:]])
        self._X = None if X is None else np.vstack([X[1:], X[-1:]])
        self._last_u = u_cmd
        self.stats.last_status = status
        self.stats.statuses[status.split(":")[0]] = self.stats.statuses.get(status.split(":")[0], 0) + 1
        err = np.full(3, np.nan)
        if x_use is not None:
            err = x_use[:3] - x_ref[0]
            err[2] = wrap_angle(err[2])
        return ControlCommand(
            motor_torque_nm=u_cmd,
            steering_rad=p[0, :4].copy(),
            track_m=float(p[0, 4]),
            body_raise_m=float(planner.raise_at(t_s)),
            gamma=int(gamma),
            behaviour=behaviour,
            solve_s=solve_s,
            solver_ok=bool(ok),
            tracking_error=err,
            info={
                "status": status,
                "n_eff": n_eff,
                "iterations": iterations,
                "x_ref": x_ref[0].copy(),
                "s_ref_m": float(self.law.s_at(t_s)),
                "v_ref_mps": float(self.law.v_at(t_s)),
                "s_robot_m": float(self._progress.s_m) if self._progress is not None else math.nan,
                "lag_m": ref_status.lag_m,
                "lag_exceeded": ref_status.lag_exceeded,
                "retimed": ref_status.retimed,
                "stop_kind": ref_status.stop_kind,
                "standstill_hold": ref_status.holding,
                "fallbacks": self.stats.fallbacks,
            },
        )
