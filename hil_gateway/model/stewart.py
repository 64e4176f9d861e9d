"""Stewart-platform kinematics of one wheel-leg: 6 electric cylinders between the body and the wheel carrier.

Leg frame: origin at the centre of the base anchors (on the body), axes parallel to the body frame
(x forward, y left, z up). The platform (wheel carrier, wheel hub and steering axis through its
centre) sits ``nominal_height_m`` below the base at the nominal pose. A ``LegPose`` is the platform's
displacement from that nominal pose:

* ``lateral_m`` outwards (+y for the left legs W1, W2; -y for the right legs W3, W4): half the track
  change, (d - d0) / 2;
* ``height_m`` downwards relative to the body = body raise above the nominal clearance;
* ``yaw_rad`` about z, counter-clockwise = the wheel's steering angle delta_i;
* ``x_m``, ``roll_rad``, ``pitch_rad`` (0 in normal use). Orientation R = Rz(yaw) Ry(pitch) Rx(roll).

Cylinder j connects base anchor b_j to platform anchor q_j: L_j = |p + R q_j - b_j|; its elongation is
L_j minus its length at the nominal pose. ``leg_ik`` is closed form; ``leg_fk`` is Newton's method on the
6-DOF pose with the analytic Jacobian dL_j/d(pose).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hil_gateway.errors import HilError
from hil_gateway.model.compiled import BufferedFunction
from hil_gateway.model.params import RobotParams

WHEEL_OUTWARD_SIGN = (1.0, 1.0, -1.0, -1.0)  # W1 FL, W2 RL, W3 FR, W4 RR
_ULPS_8 = 8.0 * float(np.finfo(float).eps)


class LegKinematicsError(HilError, ValueError):
    """Bad input to the leg kinematics or forward kinematics that does not converge."""


@dataclass(frozen=True)
class LegPose:
    """Wheel carrier pose relative to the leg's nominal pose (m, rad); see the module docstring."""

    lateral_m: float = 0.0
    height_m: float = 0.0
    yaw_rad: float = 0.0
    x_m: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0


@dataclass(frozen=True)
class LegGeometry:
    """Anchor points and cylinder limits of one leg.

    Attributes:
        base_anchors_m: 6 points (x, y, z) on the body, leg frame, m.
        platform_anchors_m: 6 points (x, y, z) on the wheel carrier, platform frame, m.
        nominal_height_m: base-to-platform vertical distance at the nominal pose, m.
        stroke_min_m, stroke_max_m: elongation limits relative to the nominal-pose length, m.
        speed_max_mps: cylinder velocity limit, m/s.
        joint_angle_max_rad: max tilt of a cylinder axis from its nominal-pose direction (hook joints), rad.
        cylinder_diameter_m: two cylinder axes closer than this collide, m.
        outward_sign: +1 for a left leg (outwards = +y), -1 for a right leg.
    """

    base_anchors_m: tuple[tuple[float, float, float], ...]
    platform_anchors_m: tuple[tuple[float, float, float], ...]
    nominal_height_m: float
    stroke_min_m: float
    stroke_max_m: float
    speed_max_mps: float
    joint_angle_max_rad: float
    cylinder_diameter_m: float
    outward_sign: float = 1.0

    def __post_init__(self) -> None:
        if len(self.base_anchors_m) != 6 or len(self.platform_anchors_m) != 6:
            raise LegKinematicsError("LegGeometry needs 6 base and 6 platform anchors")
        if not self.stroke_min_m < 0.0 < self.stroke_max_m:
            raise LegKinematicsError("LegGeometry: need stroke_min_m < 0 < stroke_max_m")
        if self.outward_sign not in (1.0, -1.0):
            raise LegKinematicsError("LegGeometry: outward_sign must be +1 or -1")

    @functools.cached_property
    def nominal_lengths_m(self) -> np.ndarray:
        """Cylinder lengths (6,) at the nominal pose, m (computed once; read-only)."""
        lengths = _lengths(_pose_vector(LegPose(), self), self)
        lengths.setflags(write=False)
        return lengths

    @classmethod
    def from_params(cls, params: RobotParams, wheel_index: int) -> LegGeometry:
        """Geometry of leg ``wheel_index`` (0..3 for W1..W4) from robot.toml [leg].

        Base anchor pair k is centred at 120 k deg on a circle of base_radius_m, the two anchors
        +-base_half_angle apart; platform pairs are centred at 60 + 120 k deg (the classic 6-6 layout).
        """
        lp = params.leg
        base, plat = [], []
        for k in range(3):
            cb = math.radians(120.0 * k)
            for sgn in (-1.0, 1.0):
                a = cb + sgn * lp.base_half_angle_rad
                base.append((lp.base_radius_m * math.cos(a), lp.base_radius_m * math.sin(a), 0.0))
        # platform anchor j must pair with base anchor j: base (k, +) joins platform pair k, (k, -)
        # joins platform pair k - 1, so that neighbouring cylinders cross as in a Stewart platform.
        for k in range(3):
            for sgn in (-1.0, 1.0):
                kk = k if sgn > 0 else (k - 1) % 3
                sp = -1.0 if sgn > 0 else 1.0
                a = math.radians(60.0 + 120.0 * kk) + sp * lp.platform_half_angle_rad
                plat.append((lp.platform_radius_m * math.cos(a), lp.platform_radius_m * math.sin(a), 0.0))
        return cls(
            base_anchors_m=tuple(base),
            platform_anchors_m=tuple(plat),
            nominal_height_m=lp.nominal_height_m,
            stroke_min_m=lp.stroke_min_m,
            stroke_max_m=lp.stroke_max_m,
            speed_max_mps=lp.cylinder_speed_max_mps,
            joint_angle_max_rad=lp.joint_angle_max_rad,
            cylinder_diameter_m=lp.cylinder_diameter_m,
            outward_sign=WHEEL_OUTWARD_SIGN[wheel_index],
        )


def leg_geometries(params: RobotParams) -> tuple[LegGeometry, LegGeometry, LegGeometry, LegGeometry]:
    """The four legs W1..W4."""
    g = [LegGeometry.from_params(params, i) for i in range(4)]
    return g[0], g[1], g[2], g[3]


# ---- internals: pose vector q = [x, y, z, roll, pitch, yaw] of the platform in the leg frame --------


def _pose_values(pose: LegPose, geom: LegGeometry) -> tuple[float, ...]:
    """The pose vector's six values, unchecked."""
    return (
        pose.x_m,
        geom.outward_sign * pose.lateral_m,
        -geom.nominal_height_m - pose.height_m,
        pose.roll_rad,
        pose.pitch_rad,
        pose.yaw_rad,
    )


def _pose_vector(pose: LegPose, geom: LegGeometry) -> np.ndarray:
    vals = (pose.x_m, pose.lateral_m, pose.height_m, pose.roll_rad, pose.pitch_rad, pose.yaw_rad)
    if not all(math.isfinite(v) for v in vals):
        raise LegKinematicsError(f"non-finite leg pose {pose}")
    return np.array(_pose_values(pose, geom))


def _pose_from_vector(q: np.ndarray, geom: LegGeometry) -> LegPose:
    return LegPose(
        lateral_m=float(geom.outward_sign * q[1]),
        height_m=float(-q[2] - geom.nominal_height_m),
        yaw_rad=float(q[5]),
        x_m=float(q[0]),
        roll_rad=float(q[3]),
        pitch_rad=float(q[4]),
    )


def _rotations(roll: float, pitch: float, yaw: float) -> tuple[np.ndarray, ...]:
    """R = Rz Ry Rx and its partial derivatives dR/droll, dR/dpitch, dR/dyaw."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    drx = np.array([[0, 0, 0], [0, -sr, -cr], [0, cr, -sr]])
    dry = np.array([[-sp, 0, cp], [0, 0, 0], [-cp, 0, -sp]])
    drz = np.array([[-sy, -cy, 0], [cy, -sy, 0], [0, 0, 0]])
    return rz @ ry @ rx, rz @ ry @ drx, rz @ dry @ rx, drz @ ry @ rx


def _leg_vectors(q: np.ndarray, geom: LegGeometry) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    rots = _rotations(q[3], q[4], q[5])
    plat = np.asarray(geom.platform_anchors_m)
    vec = q[:3] + plat @ rots[0].T - np.asarray(geom.base_anchors_m)
    return vec, rots


def _lengths(q: np.ndarray, geom: LegGeometry) -> np.ndarray:
    vec, _ = _leg_vectors(q, geom)
    return np.linalg.norm(vec, axis=1)


def _lengths_and_jacobian(q: np.ndarray, geom: LegGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Lengths (6,) and dL/dq (6, 6): dL_j/dp = n_j, dL_j/dangle = n_j . (dR/dangle q_j)."""
    vec, rots = _leg_vectors(q, geom)
    lengths = np.linalg.norm(vec, axis=1)
    n = vec / lengths[:, None]
    plat = np.asarray(geom.platform_anchors_m)
    jac = np.empty((6, 6))
    jac[:, :3] = n
    for k, dr in enumerate(rots[1:]):
        jac[:, 3 + k] = np.einsum("ij,ij->i", n, plat @ dr.T)
    return lengths, jac


# ---- public API -------------------------------------------------------------------------------------


def leg_ik(pose: LegPose, geom: LegGeometry) -> np.ndarray:
    """Cylinder elongations (6,), m, relative to the nominal-pose lengths, for ``pose`` (closed form)."""
    return _lengths(_pose_vector(pose, geom), geom) - geom.nominal_lengths_m


class _NewtonBuffers:
    """Newton's iterate and target in, residual and next iterate out: the arrays one step works on."""

    def __init__(self, q: np.ndarray, target: np.ndarray, err: np.ndarray, q_next: np.ndarray) -> None:
        self.q, self.target, self.err, self.q_next = q, target, err, q_next


def _newton(
    evaluate: Callable[[], None],
    buf: _NewtonBuffers,
    elongations_m: np.ndarray,
    geom: LegGeometry,
    guess: LegPose | None,
    tol_m: float,
    max_iter: int,
) -> LegPose:
    """Newton's method on the pose from ``guess``; ``evaluate()`` sets buf.err = max |L(q) - target| and
    buf.q_next = q - J(q)^-1 (L(q) - target) (non-finite when J is singular)."""
    e = np.asarray(elongations_m, dtype=float).reshape(-1)
    target = geom.nominal_lengths_m + e if e.shape == (6,) else None
    lengths = target.tolist() if target is not None else []  # Python floats: checks without numpy calls
    if target is None or not all(map(math.isfinite, lengths)):
        raise LegKinematicsError(f"leg_fk: need 6 finite elongations, got {elongations_m!r}")
    if min(lengths) <= 0.0:
        raise LegKinematicsError("leg_fk: elongations give a non-positive cylinder length")
    tol = max(tol_m, _ULPS_8 * max(lengths))  # floor: a few ulps of the lengths
    buf.target[:, 0] = target
    buf.q[:, 0] = _pose_vector(guess if guess is not None else LegPose(), geom)
    err = math.inf
    for _ in range(max_iter):
        evaluate()
        err = float(buf.err[0, 0])
        if err <= tol:
            return _pose_from_vector(buf.q[:, 0], geom)
        if not math.isfinite(err):  # the step before came from a singular Jacobian
            raise LegKinematicsError("leg_fk: singular Jacobian (leg at a singular pose)")
        buf.q[:] = buf.q_next
    raise LegKinematicsError(f"leg_fk: no convergence in {max_iter} iterations (residual {err:.3g} m)")


def leg_fk(
    elongations_m: np.ndarray,
    geom: LegGeometry,
    guess: LegPose | None = None,
    tol_m: float = 1e-12,
    max_iter: int = 50,
) -> LegPose:
    """Pose whose IK gives ``elongations_m`` (Newton on the 6-DOF pose, analytic Jacobian).

    Stops when max |L(q) - L_target| <= tol_m (with a floor of a few ulps of the lengths). ``guess``
    defaults to the nominal pose; pass the previous pose when tracking. Raises LegKinematicsError on
    non-finite input, a singular Jacobian or no convergence within ``max_iter``. This is the reference
    (numpy); ``LegFkSolver`` runs the same iteration compiled, for loops that call it often.
    """
    buf = _NewtonBuffers(np.zeros((6, 1)), np.zeros((6, 1)), np.zeros((1, 1)), np.zeros((6, 1)))

    def evaluate() -> None:
        lengths, jac = _lengths_and_jacobian(buf.q[:, 0], geom)
        res = lengths - buf.target[:, 0]
        buf.err[0, 0] = np.max(np.abs(res))
        try:
            buf.q_next[:, 0] = buf.q[:, 0] - np.linalg.solve(jac, res)
        except np.linalg.LinAlgError:
            buf.q_next[:] = np.nan

    return _newton(evaluate, buf, elongations_m, geom, guess, tol_m, max_iter)


def _lengths_sx(q: ca.SX, geom: LegGeometry) -> ca.SX:
    """The six cylinder lengths (SX, m) at the pose vector q (6,), as ``_lengths``."""
    cr, sr, cp, sp = ca.cos(q[3]), ca.sin(q[3]), ca.cos(q[4]), ca.sin(q[4])
    cy, sy = ca.cos(q[5]), ca.sin(q[5])
    rx = ca.blockcat([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = ca.blockcat([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = ca.blockcat([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    rot = rz @ ry @ rx
    return ca.vertcat(
        *[
            ca.norm_2(q[:3] + rot @ ca.DM(a) - ca.DM(b))
            for b, a in zip(geom.base_anchors_m, geom.platform_anchors_m, strict=True)
        ]
    )


def _newton_step_function(geom: LegGeometry) -> ca.Function:
    """CasADi (q, target) -> (max |L(q) - target|, q - J(q)^-1 (L(q) - target)) for ``geom``."""
    q, target = ca.SX.sym("q", 6), ca.SX.sym("target", 6)
    lengths = _lengths_sx(q, geom)
    res = lengths - target
    step = ca.solve(ca.jacobian(lengths, q), res)
    return ca.Function("leg_newton_step", [q, target], [ca.mmax(ca.fabs(res)), q - step])


class LegsIkSolver:
    """``leg_ik`` of several legs (one geometry each) in one CasADi call through preallocated buffers:
    about 6 us for the four legs against 30 us a leg in numpy; the elongations agree to rounding."""

    def __init__(self, geoms: Sequence[LegGeometry]) -> None:
        self.geoms = tuple(geoms)
        q = ca.SX.sym("q", 6, len(self.geoms))
        out = ca.horzcat(
            *[_lengths_sx(q[:, i], g) - ca.DM(g.nominal_lengths_m) for i, g in enumerate(self.geoms)]
        )
        self._fn = BufferedFunction(ca.Function("legs_ik", [q], [out]))

    def elongations(self, poses: Sequence[LegPose]) -> np.ndarray:
        """(legs, 6) cylinder elongations, m, one row per pose (a view of the output buffer: copy it if
        kept); the row of a pose with a non-finite field is NaN (``leg_ik`` raises on it)."""
        (qb,) = self._fn.inputs
        for i, (pose, geom) in enumerate(zip(poses, self.geoms, strict=True)):
            qb[:, i] = _pose_values(pose, geom)
        self._fn.evaluate()
        return self._fn.outputs[0].T


class LegFkSolver:
    """``leg_fk`` for one leg geometry, the Newton step a CasADi function evaluated in place through
    preallocated buffers: about 3 us a step against 60 us in numpy. Same iteration, tolerance and errors
    as ``leg_fk``; the poses agree to rounding. One instance per thread (it owns its buffers)."""

    def __init__(self, geom: LegGeometry) -> None:
        self.geom = geom
        self._fn = BufferedFunction(_newton_step_function(geom))
        (q, target), (err, q_next) = self._fn.inputs, self._fn.outputs
        self._buf = _NewtonBuffers(q, target, err, q_next)

    def solve(
        self,
        elongations_m: np.ndarray,
        guess: LegPose | None = None,
        tol_m: float = 1e-12,
        max_iter: int = 50,
    ) -> LegPose:
        """As ``leg_fk(elongations_m, geom, guess, tol_m, max_iter)``."""
        return _newton(self._fn.evaluate, self._buf, elongations_m, self.geom, guess, tol_m, max_iter)


def within_stroke(elongations_m: np.ndarray, geom: LegGeometry) -> bool:
    """True when every elongation is inside [stroke_min_m, stroke_max_m]."""
    e = np.asarray(elongations_m, dtype=float)
    return bool(np.all(e >= geom.stroke_min_m) and np.all(e <= geom.stroke_max_m))


def _segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Shortest distance between segments p0-p1 and q0-q1 (clamped closest-point parameters)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    c, b = d1 @ r, d1 @ d2
    den = a * e - b * b
    sc = float(np.clip((b * f - c * e) / den, 0.0, 1.0)) if den > 1e-14 * a * e else 0.0
    tc = (b * sc + f) / e
    if tc < 0.0:
        tc, sc = 0.0, float(np.clip(-c / a, 0.0, 1.0))
    elif tc > 1.0:
        tc, sc = 1.0, float(np.clip((b - c) / a, 0.0, 1.0))
    return float(np.linalg.norm(p0 + sc * d1 - (q0 + tc * d2)))


def reach_violations(pose: LegPose, geom: LegGeometry) -> list[str]:
    """Why ``pose`` is not reachable (empty list: reachable).

    Checks the cylinder strokes, the hook-joint tilt of every cylinder against its nominal direction and
    the clearance between any two cylinder axes (>= cylinder_diameter_m; the anchors of a pair must
    therefore be further apart than that, which the nominal pose being reachable confirms).
    """
    q = _pose_vector(pose, geom)
    vec, rots = _leg_vectors(q, geom)
    lengths = np.linalg.norm(vec, axis=1)
    out: list[str] = []
    e = lengths - geom.nominal_lengths_m
    for j in np.flatnonzero(e < geom.stroke_min_m):
        out.append(f"cylinder {j + 1} below stroke ({e[j]:.4f} < {geom.stroke_min_m} m)")
    for j in np.flatnonzero(e > geom.stroke_max_m):
        out.append(f"cylinder {j + 1} beyond stroke ({e[j]:.4f} > {geom.stroke_max_m} m)")
    nom_vec, _ = _leg_vectors(_pose_vector(LegPose(), geom), geom)
    cosang = np.einsum("ij,ij->i", vec, nom_vec) / (lengths * np.linalg.norm(nom_vec, axis=1))
    tilt = np.arccos(np.clip(cosang, -1.0, 1.0))
    for j in np.flatnonzero(tilt > geom.joint_angle_max_rad):
        out.append(f"cylinder {j + 1} joint tilt {math.degrees(tilt[j]):.1f} deg > limit")
    base = np.asarray(geom.base_anchors_m)
    top = base
    bottom = base + vec
    for i in range(6):
        for j in range(i + 1, 6):
            dist = _segment_distance(top[i], bottom[i], top[j], bottom[j])
            if dist < geom.cylinder_diameter_m:
                out.append(f"cylinders {i + 1} and {j + 1} collide ({dist:.3f} m apart)")
    return out


def is_reachable(pose: LegPose, geom: LegGeometry) -> bool:
    """True when ``pose`` keeps every cylinder inside its stroke and joint limits, without collisions."""
    return not reach_violations(pose, geom)


def clip_to_stroke(elongations_m: np.ndarray, geom: LegGeometry) -> np.ndarray:
    """Elongations clipped to the stroke limits (np.minimum / np.maximum: np.clip without its dispatch)."""
    return np.minimum(
        np.maximum(np.asarray(elongations_m, dtype=float), geom.stroke_min_m), geom.stroke_max_m
    )


def _axis_limit(
    geom: LegGeometry, field: str, direction: float, base: LegPose, cap: float, step: float
) -> float:
    """Largest v in [0, cap] such that every value in [0, v] along ``field`` (sign ``direction``) from
    ``base`` is reachable: march in ``step`` increments to the first failure, then bisect that step."""

    def ok(v: float) -> bool:
        return is_reachable(_replace(base, field, direction * v), geom)

    if not ok(0.0):
        return 0.0
    lo = 0.0
    while lo < cap:
        hi = min(lo + step, cap)
        if not ok(hi):
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if ok(mid):
                    lo = mid
                else:
                    hi = mid
            return lo
        lo = hi
    return cap


def _replace(pose: LegPose, field: str, value: float) -> LegPose:
    d = dict(pose.__dict__)
    d[field] = value
    return LegPose(**d)


def workspace_ranges(geom: LegGeometry, base: LegPose | None = None) -> dict[str, tuple[float, float]]:
    """Reachable (min, max) of lateral_m, height_m and yaw_rad, each varied alone
    (the others held at ``base``, default nominal).

    The varied field starts at 0; a range is the connected reachable interval around it
    (``is_reachable``: stroke, joint tilt, collisions), found by marching in 5 mm / 0.5 deg steps
    and bisecting; capped at 2 m / pi rad.
    """
    b = base if base is not None else LegPose()
    out: dict[str, tuple[float, float]] = {}
    for field, cap, step in (
        ("lateral_m", 2.0, 0.005),
        ("height_m", 2.0, 0.005),
        ("yaw_rad", math.pi, 0.0087),
    ):
        lo = _axis_limit(geom, field, -1.0, b, cap, step)
        hi = _axis_limit(geom, field, 1.0, b, cap, step)
        out[field] = (-lo, hi)
    return out
