"""The robot's physics as the plant emulator (and ``hil-gateway sim``) integrates it.

``PlantPhysics`` advances the model's exact plant step (eqs 3-8, RK4; ``hil_gateway.model.plant_step``,
the same integration as ``dynamics.make_plant_step`` with the parameters as inputs) at ``dt_s`` (1 ms
default, i.e. 1 kHz) with:

- motor torques as the drives produce them (held over a step),
- 24 cylinders following their targets at the velocity limit within the stroke limits, optionally
  through a first-order position loop (:func:`plant_emulator.cylinder.follow_target`),
- the wheel poses from the cylinders through the Stewart forward kinematics (``leg_fk``, Newton from the
  previous pose), refreshed every ``leg_update_period_s``: the leg yaws are the steering angles delta_i
  (eqs 1-2) and the mean lateral offset widens the track d in the model's p,
- the road grade of the scenario at the robot's arc length (``grade_at``) as a longitudinal load,
- obstacle contacts against the scenario's obstacles and the largest longitudinal wheel slip (eq 8).

Steps are integrated in chunks up to the next leg / contact update (5 ms): one call per chunk of the C
library every parameter set shares (``mapaccum`` of the 1 ms step, the same numbers as single steps;
CasADi's virtual machine when ``PhysicsOptions.compiled`` is off or gcc is missing). ``advance_steps``
takes a torque per step (the drives' slew), ``advance`` holds the last torque.

Collision rule (docs/plant-emulator.md): in path coordinates (s along the path, lateral left +), an
obstacle is hit when a wheel's footprint overlaps it (a wheel cannot roll over a box), or when the body's
footprint overlaps it and the obstacle is not lower than the body underside (clearance). An obstacle that
passes between the wheels and under the body is no contact. An obstacle counts once per passage (from the
first contact until the robot's footprint is clear of it along the path again).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil_gateway.model.dynamics import N_X
from hil_gateway.model.params import RobotParams
from hil_gateway.model.plant_step import PlantChunks, model_vector
from hil_gateway.model.stewart import LegFkSolver, LegKinematicsError, LegPose, leg_geometries, leg_ik
from plant_emulator.cylinder import follow_target

_SIDE = (1.0, 1.0, -1.0, -1.0)  # W1 FL, W2 RL, W3 FR, W4 RR: +1 left
_FRONT = (1.0, -1.0, 1.0, -1.0)
MAX_CHUNK_STEPS = 20
"""Longest chunk of steps one library function integrates (longer chunks take several calls)."""


@dataclass(frozen=True)
class PhysicsOptions:
    """Integration options.

    Attributes:
        substeps: RK4 sub-steps per ``dt_s`` inside the plant step (stiff wheel slip, see dynamics.py).
        leg_update_period_s: how often leg_fk refreshes the wheel poses, s (only when a cylinder moved).
        contact_check_period_s: how often grade and obstacle contacts are evaluated, s.
        cylinder_time_constant_s: position-loop time constant of the cylinders, s (0: they run at the
            velocity limit to their targets; see :func:`plant_emulator.cylinder.follow_target`).
        compiled: integrate with the gcc-built step (hil_gateway.model.plant_step; 3.5x faster than
            CasADi's virtual machine, the same numbers to rounding); False: the virtual machine.
    """

    substeps: int = 8
    leg_update_period_s: float = 0.005
    contact_check_period_s: float = 0.005
    cylinder_time_constant_s: float = 0.0
    compiled: bool = True


@dataclass
class ObstacleContact:
    """One contact episode: obstacle id, what touched it, plant time it began, s."""

    obstacle_id: str
    part: str
    t_s: float


class _Legs:
    """Stewart kinematics of the four legs, with the previous pose as Newton's starting guess."""

    def __init__(self, params: RobotParams) -> None:
        self.geoms = leg_geometries(params)
        self._fk = [LegFkSolver(g) for g in self.geoms]
        nominal = LegPose()
        self.nominal_elongations = np.array([leg_ik(nominal, g) for g in self.geoms])
        self.poses: list[LegPose] = [nominal for _ in range(4)]

    def forward(self, elongations_m: np.ndarray, legs: Any = range(4)) -> list[int]:
        """Refresh the poses of ``legs`` (indices 0..3) from their elongations.

        Returns the legs whose elongations have no assembly (leg_fk fails: the mechanism would bind);
        their poses stay as they were.
        """
        failed = []
        for i in legs:
            try:
                self.poses[i] = self._fk[i].solve(elongations_m[i], guess=self.poses[i])
            except LegKinematicsError:
                failed.append(int(i))
        return failed


class PlantPhysics:
    """Robot physics: see the module docstring. SI units throughout.

    Args:
        params: robot parameters (robot.toml).
        scenario: provides surface, initial_state, path (project), grade_at(s) and obstacles.
        dt_s: integration step, s (<= 1 ms keeps >= 1 kHz).
        options: integration options.
        initial_state: (10,) state at t = 0; default ``scenario.initial_state``.
    """

    def __init__(
        self,
        params: RobotParams,
        scenario: Any,
        dt_s: float = 0.001,
        options: PhysicsOptions | None = None,
        initial_state: Any = None,
    ) -> None:
        if not 0.0 < dt_s <= 0.001 + 1e-12:
            raise ValueError(f"dt_s must be in (0, 0.001] s (>= 1 kHz), got {dt_s}")
        self.params = params
        self.scenario = scenario
        self.dt_s = float(dt_s)
        self.options = options or PhysicsOptions()
        x0 = scenario.initial_state if initial_state is None else initial_state
        self.state: np.ndarray = np.asarray(x0, float).copy()
        if self.state.shape != (N_X,) or not np.all(np.isfinite(self.state)):
            raise ValueError(f"initial state must be {N_X} finite values, got {x0!r}")
        self.t_s = 0.0
        self._steps = 0
        self._u = np.zeros(4)
        self._legs = _Legs(params)
        self.cylinder_positions_m: np.ndarray = self._legs.nominal_elongations.copy()
        self._cyl_target = self.cylinder_positions_m.copy()
        self._legs_dirty = np.zeros(4, bool)
        self._good_elong = self.cylinder_positions_m.copy()  # last elongations with a valid leg pose
        self._bound_target: list[np.ndarray | None] = [None] * 4
        self.leg_binds = 0
        self._leg_every = max(1, round(self.options.leg_update_period_s / self.dt_s))
        self._contact_every = max(1, round(self.options.contact_check_period_s / self.dt_s))
        self._theta = model_vector(params, scenario.surface)
        self._chunks = PlantChunks(
            self.dt_s,
            self.options.substeps,
            min(self._leg_every, self._contact_every, MAX_CHUNK_STEPS),
            self.options.compiled,
        )
        lp = params.leg
        self._stroke = (lp.stroke_min_m, lp.stroke_max_m)
        self._cyl_speed = lp.cylinder_speed_max_mps
        self.collisions = 0
        self.contacts: list[ObstacleContact] = []
        self._in_contact: set[str] = set()
        self.max_abs_slip = 0.0
        self.window_max_abs_slip = 0.0  # largest |lambda_i| since the last take_window_slip()
        self.elevation_m = 0.0
        self.s_m, self.lateral_m = self._project()
        self.grade_rad = float(scenario.grade_at(self.s_m))
        self._p = np.zeros(6)
        self._update_p()

    # ---- inputs ---------------------------------------------------------------------------------
    def set_motor_torque(self, u_nm: Any) -> None:
        """Motor torques the drives produce, N m at the motor shaft, W1..W4 (held until changed)."""
        u = np.asarray(u_nm, float).reshape(-1)
        if u.shape != (4,) or not np.all(np.isfinite(u)):
            raise ValueError(f"motor torque must be 4 finite values (N m), got {u_nm!r}")
        self._u = u.copy()

    def set_cylinder_targets(self, elong_m: Any) -> None:
        """Target elongations of the 24 cylinders, m, shape (4 legs, 6 cylinders)."""
        t = np.asarray(elong_m, float)
        if t.shape != (4, 6) or not np.all(np.isfinite(t)):
            raise ValueError(f"cylinder targets must be a finite (4, 6) array (m), got shape {t.shape}")
        self._cyl_target = t.copy()

    # ---- outputs --------------------------------------------------------------------------------
    @property
    def leg_poses(self) -> list[LegPose]:
        """Wheel poses (LegPose, from leg_fk) of legs 1..4."""
        return list(self._legs.poses)

    @property
    def steps(self) -> int:
        """Integration steps done so far (t_s = steps x dt_s)."""
        return self._steps

    @property
    def motor_torque_nm(self) -> np.ndarray:
        """Torques currently applied, N m."""
        return self._u.copy()

    @property
    def steering_rad(self) -> np.ndarray:
        """Steering angles delta_1..4 (the leg yaws), rad."""
        return self._p[:4].copy()

    @property
    def track_m(self) -> float:
        """Track width d the model sees: nominal plus the mean lateral offsets of both sides, m."""
        return float(self._p[4])

    @property
    def body_raise_m(self) -> float:
        """Mean body raise over the four legs, m."""
        return float(np.mean([p.height_m for p in self._legs.poses]))

    @property
    def clearance_m(self) -> float:
        """Height of the body underside above the ground, m."""
        return self.params.clearance_nominal_m + self.body_raise_m

    @property
    def p(self) -> np.ndarray:
        """Current parameter vector of the model (delta1..4, track_m, grade_rad)."""
        return self._p.copy()

    # ---- integration ----------------------------------------------------------------------------
    def advance(self, duration_s: float) -> None:
        """Integrate for ``duration_s`` (rounded to whole steps of dt_s), holding the motor torque."""
        n = round(duration_s / self.dt_s)
        if n < 0:
            raise ValueError(f"cannot advance by a negative duration {duration_s} s")
        self.advance_steps(np.tile(self._u, (n, 1)))

    def advance_steps(self, torques_nm: Any) -> np.ndarray:
        """Integrate one step per row of ``torques_nm`` ((n, 4) motor torques, N m, one row per dt_s).

        Returns the states at the step boundaries, shape (n + 1, 10): row 0 is the state before the first
        step, row k the state after step k. The last row's torque stays applied afterwards.
        """
        u_all = np.asarray(torques_nm, float).reshape(-1, 4)
        if not np.all(np.isfinite(u_all)):
            raise ValueError("motor torques must be finite (N m)")
        n = u_all.shape[0]
        out = np.empty((n + 1, N_X))
        out[0] = self.state
        k = 0
        while k < n:
            # chunks end on the leg / contact grid, so those run exactly as with single steps
            m = min(
                n - k,
                self._leg_every - self._steps % self._leg_every,
                self._contact_every - self._steps % self._contact_every,
            )
            out[k + 1 : k + 1 + m] = self._chunk(u_all[k : k + m])
            k += m
        if n:
            self._u = u_all[-1].copy()
        return out

    def _chunk(self, u: np.ndarray) -> np.ndarray:
        """``len(u)`` steps with p held (at most up to the next leg / contact update); states (m, 10)."""
        m = u.shape[0]
        dt = self.dt_s
        if not np.array_equal(self.cylinder_positions_m, self._cyl_target):
            lo, hi = self._stroke
            # m steps of the velocity limit towards a fixed goal = one step of m dt
            new = follow_target(
                self.cylinder_positions_m,
                self._cyl_target,
                m * dt,
                self._cyl_speed,
                lo,
                hi,
                self.options.cylinder_time_constant_s,
            )
            for i, bound in enumerate(self._bound_target):
                if bound is not None:
                    if np.array_equal(bound, self._cyl_target[i]):
                        new[i] = self.cylinder_positions_m[i]  # stalled until the target changes
                    else:
                        self._bound_target[i] = None
            self._legs_dirty |= np.any(new != self.cylinder_positions_m, axis=1)
            self.cylinder_positions_m = new
        xs = self._chunks.run(self.state, u, self._p, self._theta)
        if not np.all(np.isfinite(xs)):
            raise RuntimeError(f"plant integration diverged after t = {self.t_s:.4f} s: state {xs[-1]}")
        vx = np.concatenate([[self.state[3]], xs[:, 3]])
        self.elevation_m += float(np.sum(0.5 * (vx[1:] + vx[:-1])) * dt * math.sin(self.grade_rad))
        self._record_slip(xs)
        self.state = xs[-1].copy()
        self._steps += m
        self.t_s = self._steps * dt
        if self._steps % self._leg_every == 0 and self._legs_dirty.any():
            dirty = np.flatnonzero(self._legs_dirty)
            failed = self._legs.forward(self.cylinder_positions_m, dirty)
            for i in dirty:
                if i in failed:  # no assembly: the leg binds, its cylinders stall where they were fine
                    self.cylinder_positions_m[i] = self._good_elong[i]
                    self._bound_target[i] = self._cyl_target[i].copy()
                    self.leg_binds += 1
                else:
                    self._good_elong[i] = self.cylinder_positions_m[i]
            self._legs_dirty[:] = False
            self._update_p()
        if self._steps % self._contact_every == 0:
            self.s_m, self.lateral_m = self._project()
            self.grade_rad = float(self.scenario.grade_at(self.s_m))
            self._p[5] = self.grade_rad
            self._check_contacts()
        return xs

    # ---- internals ------------------------------------------------------------------------------
    def _update_p(self) -> None:
        poses = self._legs.poses
        self._p[:4] = [pose.yaw_rad for pose in poses]
        self._p[4] = self.params.track_nominal_m + 0.5 * sum(pose.lateral_m for pose in poses)
        self._p[5] = self.grade_rad

    def _wheel_positions(self) -> list[tuple[float, float]]:
        """Body coordinates of the wheel contact points, m (legs' lateral and x offsets included)."""
        half_l = 0.5 * self.params.wheelbase_m
        half_d = 0.5 * self.params.track_nominal_m
        out = []
        for i, pose in enumerate(self._legs.poses):
            out.append((_FRONT[i] * half_l + pose.x_m, _SIDE[i] * (half_d + pose.lateral_m)))
        return out

    def _record_slip(self, xs: np.ndarray) -> None:
        """Largest |lambda_i| (eq 8 with the model's floor v_min) over the states ``xs`` (m, 10)."""
        vx, vy, r = xs[:, 3:4], xs[:, 4:5], xs[:, 5:6]
        xi = 0.5 * self.params.wheelbase_m * np.asarray(_FRONT)
        yi = 0.5 * self._p[4] * np.asarray(_SIDE)
        d = self._p[:4]
        v_wx = np.cos(d) * (vx - yi * r) + np.sin(d) * (vy + xi * r)
        wr = xs[:, 6:10] * self.params.wheel_radius_m
        den = np.maximum(np.maximum(np.abs(wr), np.abs(v_wx)), self.params.v_min_mps)
        lam = float(np.max(np.abs((wr - v_wx) / den)))
        if lam > self.max_abs_slip:
            self.max_abs_slip = lam
        if lam > self.window_max_abs_slip:
            self.window_max_abs_slip = lam

    def take_window_slip(self) -> float:
        """Largest |lambda_i| (eq 8) since the previous call (one control period, say); restarts it."""
        lam, self.window_max_abs_slip = self.window_max_abs_slip, 0.0
        return lam

    def _project(self) -> tuple[float, float]:
        return self.scenario.path.project(float(self.state[0]), float(self.state[1]))

    def _check_contacts(self) -> None:
        obstacles = getattr(self.scenario, "obstacles", None) or []
        if not obstacles:
            return
        # broad phase: a part's extent along the path lies within `reach` of the body centre (its centre's
        # distance plus its half-diagonal), so an obstacle beyond it is clear (a passage ended) for sure
        prm = self.params
        wheels = self._wheel_positions()
        body_width = prm.track_nominal_m - prm.wheel_width_m
        reach = max(
            max(math.hypot(bx, by) for bx, by in wheels)
            + math.hypot(prm.wheel_radius_m, 0.5 * prm.wheel_width_m),
            math.hypot(0.5 * prm.length_m, 0.5 * body_width),
        )
        near = []
        for ob in obstacles:
            if ob.s_m < self.s_m + reach and ob.s_m + ob.length_m > self.s_m - reach:
                near.append(ob)
            else:
                self._in_contact.discard(ob.id)
        if not near:
            return
        path_psi = self.scenario.path.pose_at(self.s_m)[2]
        rel = float(self.state[2]) - path_psi
        c, s = math.cos(rel), math.sin(rel)
        s0, n0 = self.s_m, self.lateral_m

        def to_path(bx: float, by: float) -> tuple[float, float]:
            return s0 + c * bx - s * by, n0 + s * bx + c * by

        def box(cs: float, cn: float, half_len: float, half_wid: float, angle: float) -> tuple[float, ...]:
            ca_, sa_ = abs(math.cos(angle)), abs(math.sin(angle))
            hs = half_len * ca_ + half_wid * sa_
            hn = half_len * sa_ + half_wid * ca_
            return cs - hs, cs + hs, cn - hn, cn + hn

        parts: list[tuple[str, tuple[float, ...], bool]] = []
        for i, (bx, by) in enumerate(wheels):
            ws, wn = to_path(bx, by)
            parts.append(
                (
                    f"wheel{i + 1}",
                    box(ws, wn, prm.wheel_radius_m, 0.5 * prm.wheel_width_m, rel + self._p[i]),
                    True,
                )
            )
        bs, bn = to_path(0.0, 0.0)
        parts.append(("body", box(bs, bn, 0.5 * prm.length_m, 0.5 * body_width, rel), False))
        clearance = self.clearance_m
        s_lo = min(b[0] for _, b, _ in parts)
        s_hi = max(b[1] for _, b, _ in parts)
        for ob in near:
            o = (
                ob.s_m,
                ob.s_m + ob.length_m,
                ob.lateral_m - 0.5 * ob.width_m,
                ob.lateral_m + 0.5 * ob.width_m,
            )
            if not (s_lo < o[1] and o[0] < s_hi):  # robot clear of it along the path: a passage ended
                self._in_contact.discard(ob.id)
                continue
            if ob.id in self._in_contact:
                continue
            for name, b, always in parts:
                overlap = b[0] < o[1] and o[0] < b[1] and b[2] < o[3] and o[2] < b[3]
                if overlap and (always or ob.height_m >= clearance):
                    self._in_contact.add(ob.id)
                    self.collisions += 1
                    self.contacts.append(ObstacleContact(ob.id, name, self.t_s))
                    break


@dataclass
class PhysicsSnapshot:
    """Plain copy of what a run records per control period (for logs and tests)."""

    t_s: float
    state: np.ndarray
    motor_torque_nm: np.ndarray
    cylinder_positions_m: np.ndarray
    track_m: float
    body_raise_m: float
    collisions: int
    max_abs_slip: float
    extra: dict = field(default_factory=dict)

    @classmethod
    def of(cls, ph: PlantPhysics) -> PhysicsSnapshot:
        """Snapshot of ``ph`` now."""
        return cls(
            t_s=ph.t_s,
            state=ph.state.copy(),
            motor_torque_nm=ph.motor_torque_nm,
            cylinder_positions_m=ph.cylinder_positions_m.copy(),
            track_m=ph.track_m,
            body_raise_m=ph.body_raise_m,
            collisions=ph.collisions,
            max_abs_slip=ph.max_abs_slip,
        )
