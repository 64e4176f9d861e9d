"""The plant's integration step as one compiled library for every parameter set (eqs 3-8, RK4).

``dynamics.make_plant_step`` bakes the robot parameters and the surface into the SX graph, so each plant
profile, seed and surface is a new CasADi function, evaluated by CasADi's virtual machine (about 40 us
per 1 ms step with 8 RK4 sub-steps). Here the model's physical parameters are an input vector theta
(``ROBOT_INPUTS`` of RobotParams, then the surface's c1, c2, c3), so the generated C code depends only on
the step (dt_s, sub-steps) and one gcc build serves every parameter set (cached on disk by
``hil_gateway.model.compiled``).

While the graph is built, ``_Symbols`` stands in for RobotParams and BurckhardtSurface: every declared
attribute is a symbol and any other raises AttributeError, so no parameter can end up in the code as a
constant (that would make the one library wrong for the other parameter sets).

``PlantChunks.run(x, U, p, theta)`` integrates len(U) steps of dt_s with p held; the chunk lengths 1 ..
``max_chunk`` are functions of the same library.
"""

from __future__ import annotations

import functools
from typing import Any

import casadi as ca
import numpy as np

from hil_gateway.model.compiled import BufferedFunction, compile_functions
from hil_gateway.model.dynamics import N_P, N_U, N_X, continuous_dynamics, rk4_substeps
from hil_gateway.model.params import BurckhardtSurface, RobotParams

ROBOT_INPUTS: tuple[str, ...] = (
    "wheelbase_m",
    "mass_kg",
    "gravity_mps2",
    "wheel_radius_m",
    "yaw_inertia_kgm2",
    "wheel_inertia_kgm2",
    "k_motor",
    "viscous_nms",
    "coulomb_nm",
    "coulomb_smoothing_radps",
    "v_min_mps",
    "slip_cap",
)
"""RobotParams attributes the exact plant model reads (the first entries of theta)."""

SURFACE_INPUTS: tuple[str, ...] = ("c1", "c2", "c3")
"""BurckhardtSurface coefficients (the last entries of theta, eq 6)."""

N_THETA = len(ROBOT_INPUTS) + len(SURFACE_INPUTS)


class _Symbols:
    """Attribute access to SX symbols for the declared names; any other attribute raises."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self._sym = {n: ca.SX.sym(n) for n in names}

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["_sym"][name]
        except KeyError:
            raise AttributeError(
                f"the compiled plant step has no input {name!r} (add it to plant_step.ROBOT_INPUTS)"
            ) from None

    def vector(self, names: tuple[str, ...]) -> ca.SX:
        return ca.vertcat(*(self._sym[n] for n in names))


def model_vector(params: RobotParams, surface: str | BurckhardtSurface) -> np.ndarray:
    """theta (N_THETA,): the plant model's parameters of ``params`` on ``surface`` (SI units)."""
    surf = params.surface(surface) if isinstance(surface, str) else surface
    vals = [getattr(params, n) for n in ROBOT_INPUTS] + [getattr(surf, n) for n in SURFACE_INPUTS]
    return np.array(vals, dtype=float)


def symbolic_step(dt_s: float, substeps: int) -> ca.Function:
    """``plant_step_theta(x, u, p, theta) -> x_next``: ``substeps`` RK4 steps of the exact model (eqs 3-8)
    over dt_s with u, p and theta held; the same integration as ``dynamics.make_plant_step``."""
    if not dt_s > 0 or substeps < 1:
        raise ValueError(f"plant step: need dt_s > 0 and substeps >= 1, got {dt_s}, {substeps}")
    robot, surf = _Symbols(ROBOT_INPUTS), _Symbols(SURFACE_INPUTS)
    x = ca.SX.sym("x", N_X)
    u = ca.SX.sym("u", N_U)
    p = ca.SX.sym("p", N_P)
    theta = ca.vertcat(robot.vector(ROBOT_INPUTS), surf.vector(SURFACE_INPUTS))
    xs = ca.SX.sym("xs", N_X)
    f = ca.Function("f_theta", [xs, u, p, theta], [continuous_dynamics(xs, u, p, robot, surf)])
    xk = rk4_substeps(f, x, dt_s, substeps, u, p, theta)
    return ca.Function("hil_plant_step_theta", [x, u, p, theta], [xk])


def _chunk(step: ca.Function, m: int) -> ca.Function:
    """(x (10,), U (4, m), p (6,), theta) -> X (10, m): m steps, p and theta held."""
    x, U = ca.MX.sym("x", N_X), ca.MX.sym("U", N_U, m)
    p, th = ca.MX.sym("p", N_P), ca.MX.sym("theta", N_THETA)
    acc = step.mapaccum(f"hil_plant_acc_{m}", m)
    X = acc(x, U, ca.repmat(p, 1, m), ca.repmat(th, 1, m))
    return ca.Function(f"hil_plant_chunk_{m}", [x, U, p, th], [X])


@functools.lru_cache(maxsize=8)
def chunk_functions(dt_s: float, substeps: int, max_chunk: int, compile: bool = True) -> tuple[tuple, str]:
    """((chunk function of m = 1 .. max_chunk steps), how): C-compiled in one library when ``compile``
    and gcc works (how "compiled" / "cached"), else CasADi's virtual machine (how says why).

    Memoised per step: the functions are pure, and building them costs a code generation."""
    step = symbolic_step(dt_s, substeps)
    fns = tuple(_chunk(step, m) for m in range(1, max_chunk + 1))
    return compile_functions(fns, f"hil_plant_{substeps}", compile)


class PlantChunks:
    """Evaluates the chunk functions into preallocated buffers (one set per user: not shared)."""

    def __init__(self, dt_s: float, substeps: int, max_chunk: int, compile: bool = True) -> None:
        if max_chunk < 1:
            raise ValueError(f"max_chunk must be >= 1, got {max_chunk}")
        fns, self.build = chunk_functions(float(dt_s), int(substeps), int(max_chunk), bool(compile))
        self.max_chunk = max_chunk
        self._fns = [BufferedFunction(fn) for fn in fns]

    def run(self, x: np.ndarray, U: np.ndarray, p: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """States (m, 10) after each of the m = len(U) steps (U (m, 4) motor torques, N m) from x."""
        m = U.shape[0]
        out = np.empty((m, N_X))
        k = 0
        while k < m:
            n = min(m - k, self.max_chunk)
            (X,) = self._fns[n - 1].call(x, U[k : k + n].T, p, theta)
            out[k : k + n] = X.T
            x = out[k + n - 1]
            k += n
        return out
