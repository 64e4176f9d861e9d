"""Planar body + wheel dynamics of the four wheel-leg robot (paper eqs 3-5 with 6-8), in CasADi.

One source for both users: the controller builds its prediction model from ``continuous_dynamics``
(usually ``smooth=True``), the plant emulator integrates ``make_plant_step`` (exact variant, RK4).

State x (10): X, Y (m, world, X east, Y north), psi (rad, CCW from X), vx, vy (m/s, body frame,
x forward, y left), r (rad/s yaw rate), w1..w4 (rad/s wheel speeds, positive rolling forward).
Input u (4): motor torque, N m at the motor shaft; the wheel receives T_e = k_i u_i (eq 5).
Parameters p (6): delta1..delta4 (rad, steering), track_m (d, m), grade_rad (positive uphill).
Wheels W1 FL, W2 RL, W3 FR, W4 RR at (x_i, y_i) = (+l/2, +d/2), (-l/2, +d/2), (+l/2, -d/2), (-l/2, -d/2).

Equations (consistent rederivation; deviations from the paper in docs/model.md)::

    contact velocity   v_ix = vx - y_i r,  v_iy = vy + x_i r                       (eq 4)
    wheel frame        v_wx = v_ix cos d_i + v_iy sin d_i,  v_wy = -v_ix sin d_i + v_iy cos d_i
    tire               (F_xi, F_yi) = tire_forces(w_i R, v_wx, v_wy, F_z)           (eqs 6-8)
    body frame         F_xbi = F_xi cos d_i - F_yi sin d_i,  F_ybi = F_xi sin d_i + F_yi cos d_i
    body               m (vx' - r vy) = sum F_xbi - m g sin(grade)                   (eq 3)
                       m (vy' + r vx) = sum F_ybi                                    (eq 3)
                       I r'           = sum (x_i F_ybi - y_i F_xbi)                  (eq 3)
    wheel              J_w w_i' = k_i u_i - T_s(w_i) - F_xi R                        (eq 5)
    resistance         T_s(w) = b w + T_c tanh(w / w_c)
    load               F_z = m g cos(grade) / 4  (static share, no load transfer)
    kinematics         X' = vx cos psi - vy sin psi,  Y' = vx sin psi + vy cos psi,  psi' = r
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from hil_gateway.model.params import BurckhardtSurface, RobotParams
from hil_gateway.model.tire import tire_forces

STATE_NAMES: tuple[str, ...] = ("X", "Y", "psi", "vx", "vy", "r", "w1", "w2", "w3", "w4")
PARAM_NAMES: tuple[str, ...] = ("delta1", "delta2", "delta3", "delta4", "track_m", "grade_rad")
INPUT_NAMES: tuple[str, ...] = ("u1", "u2", "u3", "u4")
N_X = len(STATE_NAMES)
N_U = len(INPUT_NAMES)
N_P = len(PARAM_NAMES)

# wheel position signs (x_i = sx l/2, y_i = sy d/2), W1 FL, W2 RL, W3 FR, W4 RR
_WHEEL_SIGNS = ((1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0))


def _surface(params: RobotParams, surface: str | BurckhardtSurface) -> BurckhardtSurface:
    # a surface object is used as it is (also plant_step's symbolic stand-in for one)
    return params.surface(surface) if isinstance(surface, str) else surface


def transmission_resistance(w_radps: Any, params: RobotParams) -> Any:
    """T_s(w) = b w + T_c tanh(w / w_c), N m at the wheel (eq 5; smooth Coulomb, both variants)."""
    return params.viscous_nms * w_radps + params.coulomb_nm * ca.tanh(
        w_radps / params.coulomb_smoothing_radps
    )


def wheel_forces(x: Any, p: Any, params: RobotParams, surface: str | BurckhardtSurface, smooth: bool) -> dict:
    """Per-wheel intermediate quantities (lists of 4): contact velocities, tire and body-frame forces.

    Keys: v_wx, v_wy (m/s), fx, fy (N, wheel frame), fxb, fyb (N, body frame), pos ((x_i, y_i), m), fz (N).
    """
    surf = _surface(params, surface)
    vx, vy, r = x[3], x[4], x[5]
    track, grade = p[4], p[5]
    half_l = 0.5 * params.wheelbase_m
    fz = params.mass_kg * params.gravity_mps2 * ca.cos(grade) / 4.0
    out: dict[str, list] = {k: [] for k in ("v_wx", "v_wy", "fx", "fy", "fxb", "fyb", "pos")}
    for i, (sx, sy) in enumerate(_WHEEL_SIGNS):
        xi, yi = sx * half_l, sy * 0.5 * track
        delta = p[i]
        c, s = ca.cos(delta), ca.sin(delta)
        v_ix = vx - yi * r
        v_iy = vy + xi * r
        v_wx = c * v_ix + s * v_iy
        v_wy = -s * v_ix + c * v_iy
        fx, fy = tire_forces(x[6 + i] * params.wheel_radius_m, v_wx, v_wy, fz, surf, params, smooth)
        out["v_wx"].append(v_wx)
        out["v_wy"].append(v_wy)
        out["fx"].append(fx)
        out["fy"].append(fy)
        out["fxb"].append(fx * c - fy * s)
        out["fyb"].append(fx * s + fy * c)
        out["pos"].append((xi, yi))
    out["fz"] = fz
    return out


def _continuous_symbolic(x: Any, u: Any, p: Any, params: RobotParams, surface: Any, smooth: bool) -> Any:
    psi, vx, vy, r = x[2], x[3], x[4], x[5]
    grade = p[5]
    m, inertia = params.mass_kg, params.yaw_inertia_kgm2
    wf = wheel_forces(x, p, params, surface, smooth)
    sum_fx = sum(wf["fxb"])
    sum_fy = sum(wf["fyb"])
    yaw_moment = sum(
        xi * fyb - yi * fxb for (xi, yi), fxb, fyb in zip(wf["pos"], wf["fxb"], wf["fyb"], strict=True)
    )
    dvx = (sum_fx - m * params.gravity_mps2 * ca.sin(grade)) / m + r * vy
    dvy = sum_fy / m - r * vx
    dr = yaw_moment / inertia
    jw, k, rw = params.wheel_inertia_kgm2, params.k_motor, params.wheel_radius_m
    dw = [(k * u[i] - transmission_resistance(x[6 + i], params) - wf["fx"][i] * rw) / jw for i in range(4)]
    return ca.vertcat(
        vx * ca.cos(psi) - vy * ca.sin(psi),
        vx * ca.sin(psi) + vy * ca.cos(psi),
        r,
        dvx,
        dvy,
        dr,
        *dw,
    )


def continuous_dynamics(
    x: Any, u: Any, p: Any, params: RobotParams, surface: str | BurckhardtSurface, smooth: bool = False
) -> Any:
    """xdot = f(x, u, p) (eqs 3-8), see the module docstring.

    x (10,), u (4,), p (6,) as casadi SX/MX (returns the same type, a column) or numeric arrays (returns a
    numpy (10,) array). ``smooth=True`` is the optimizer's variant (smooth max/abs/min in the slips,
    eq 8; epsilons in robot.toml [tire]); it is finite and differentiable everywhere, incl. standstill.
    The numeric path builds a casadi Function per call: in loops use ``make_dynamics_function``.
    """
    if isinstance(x, ca.SX | ca.MX):
        return _continuous_symbolic(x, u, p, params, surface, smooth)
    f = make_dynamics_function(params, surface, smooth)
    return np.asarray(f(np.asarray(x, float), np.asarray(u, float), np.asarray(p, float))).ravel()


def make_dynamics_function(
    params: RobotParams, surface: str | BurckhardtSurface, smooth: bool = False
) -> ca.Function:
    """casadi.Function ``f(x, u, p) -> xdot`` built on SX from ``continuous_dynamics``."""
    x = ca.SX.sym("x", N_X)
    u = ca.SX.sym("u", N_U)
    p = ca.SX.sym("p", N_P)
    name = "f_smooth" if smooth else "f"
    return ca.Function(
        name, [x, u, p], [_continuous_symbolic(x, u, p, params, surface, smooth)], ["x", "u", "p"], ["xdot"]
    )


def make_plant_step(
    params: RobotParams, surface: str | BurckhardtSurface, dt_s: float = 1e-3, substeps: int = 8
) -> ca.Function:
    """casadi.Function ``plant_step(x, u, p) -> x_next``: ``substeps`` RK4 steps of the exact model over dt_s.

    u and p are held over dt_s. The wheel-slip dynamics are stiff (time constant roughly
    J_w max(v, v_min) / (R^2 F_z c1 c2); the eigenvalues give 0.096 ms at v <= v_min = 0.2 m/s, 0.48 ms at
    1 m/s, docs/model.md); RK4 is stable for h |lambda| < 2.78, so the default 8 sub-steps at dt_s = 1 ms
    (h = 125 us) keep h |lambda| <= 1.3.
    The whole dt_s step is one SX function, i.e. one call per step from Python.
    """
    if not dt_s > 0 or substeps < 1:
        raise ValueError(f"make_plant_step: need dt_s > 0 and substeps >= 1, got {dt_s}, {substeps}")
    f = make_dynamics_function(params, surface, smooth=False)
    x = ca.SX.sym("x", N_X)
    u = ca.SX.sym("u", N_U)
    p = ca.SX.sym("p", N_P)
    xk = rk4_substeps(f, x, dt_s, substeps, u, p)
    return ca.Function("plant_step", [x, u, p], [xk], ["x", "u", "p"], ["x_next"])


def rk4_substeps(f: ca.Function, x: Any, dt_s: float, substeps: int, *held: Any) -> Any:
    """``substeps`` classical RK4 steps of xdot = f(x, *held) over dt_s (the plant step's integration;
    also hil_gateway.model.plant_step's)."""
    h = dt_s / substeps
    xk = x
    for _ in range(substeps):
        k1 = f(xk, *held)
        k2 = f(xk + 0.5 * h * k1, *held)
        k3 = f(xk + 0.5 * h * k2, *held)
        k4 = f(xk + h * k3, *held)
        xk = xk + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return xk


def nominal_p(
    params: RobotParams, steering_rad: Any = (0.0, 0.0, 0.0, 0.0), grade_rad: float = 0.0
) -> np.ndarray:
    """p vector (6,) for given steering angles, the nominal track and a grade."""
    return np.array([*np.asarray(steering_rad, float), params.track_nominal_m, grade_rad])


def rolling_state(speed_mps: float, params: RobotParams, psi_rad: float = 0.0) -> np.ndarray:
    """State (10,) at the origin driving straight at ``speed_mps`` with wheels rolling without slip."""
    w = speed_mps / params.wheel_radius_m
    return np.array([0.0, 0.0, psi_rad, speed_mps, 0.0, 0.0, w, w, w, w])
