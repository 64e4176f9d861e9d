"""The MPC problem (eqs 12-15) and its two solvers: real-time iteration (RTI) and the IPOPT baseline.

Prediction model: the model's ``continuous_dynamics`` (smooth variant), discretised at h = dt_s by the
implicit (backward) Euler step, which is L-stable and keeps the stiff wheel-slip modes at their
quasi-steady state::

    x_{k+1} = F(x_k, u_k, p_k)   defined by   G = x_{k+1} - x_k - h f(x_{k+1}, u_k, p_k) = 0

Its sensitivities are exact (implicit function theorem at the solution z = F(x, u, p))::

    dF/dx = M(z)^-1,   dF/du = M(z)^-1 h B(z),   M(z) = I - h A(z),   A = df/dx, B = df/du

(Before, the step was the linearly-implicit Euler F = x + (I - hA(x))^-1 h f(x) with the dA/dx terms
dropped from its sensitivities; that map itself is chaotic in turns of radius <= 4 m at h = 20 ms:
the wheel speeds jump by tens of rad/s from step to step while the true dynamics settle. See
docs/controller.md "Prediction model".)

Problem at cycle j (inputs blocked: u_k = U_min(k, Nc-1)); N = Np, N_eff = horizon after the cut (eq 13)::

    min   sum_{k=1..N_eff} e_k' Q e_k + sum_{k=0..N_eff-1} u_k' R u_k + e_N_eff' S e_N_eff    (eq 12, 14)
          + w_s sum (|sigma_k| - db)_+^2 + w_du sum |u_k - u_{k-1}|^2                        (chi, rate)
    s.t.  x_0 = x(t_j),  G(x_{k+1}, x_k, u_k, p_k) = 0,  u_min <= U <= u_max                    (eq 15)

with e_k = [X, Y, psi]_k - x*(t_j + k h) (normalised, see ControllerConfig). p_k carries the per-stage
steering (eqs 1-2) and track width d(t_j + k h): constant while Gamma = 0, varying while Gamma = 1.

RTI: one Gauss-Newton SQP step per cycle on the multiple-shooting form (the states are iterates, so
each cycle also takes one Newton step on the implicit-Euler equations), linearised along the shifted
previous trajectory. Linearisation and condensing run in one C-generated CasADi function
(``RtiFunctions.lin``); numpy forms the Gauss-Newton rows from its output and J'J with one BLAS call;
the QP is dense in the Nc*4 blocked inputs (one linear solve if the bounds are inactive, else daqp).
A safeguard backtracks the step on a merit function (cost + shooting-gap penalty) and rejects
diverging plans (``RtiSolver``).

IPOPT: the same multiple-shooting NLP with the implicit-Euler residuals as equality constraints,
solved to convergence.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.nlp_codegen import compiled_nlpsol
from hil_gateway.model import block_solve
from hil_gateway.model.compiled import BufferedFunction, compile_function
from hil_gateway.model.dynamics import N_P, N_U, N_X, continuous_dynamics
from hil_gateway.model.params import RobotParams

OUT_IDX = (0, 1, 2)
"""State indices of the tracked outputs [X, Y, psi]."""

N_ROWS = 3 + N_U
"""Gauss-Newton residual rows per stage: 3 tracked outputs + 4 slip velocities."""

_WHEEL_SIGNS = ((1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0))


@dataclass
class StageData:
    """The data of one MPC problem (arrays over the horizon, SI).

    Attributes:
        x0: (10,) measured state.
        x_ref: (N+1, 3) reference [X, Y, psi] at t_j + k h.
        p: (N, 6) stage parameters (steering rad x4, track m, grade rad).
        n_eff: horizon length after the cut, steps.
        u_prev: (4,) torque applied in the previous cycle, N m (input-rate penalty); None: no penalty on
            the first input's change.
        slip_band_mps: the slip dead band of this problem, m/s (``ControllerConfig.slip_band_mps`` of the
            robot's speed); None: ``slip_deadband_mps``.
    """

    x0: np.ndarray
    x_ref: np.ndarray
    p: np.ndarray
    n_eff: int
    u_prev: np.ndarray | None = None
    slip_band_mps: float | None = None

    def band_mps(self, cfg: ControllerConfig) -> float:
        """The slip dead band to use, m/s."""
        return cfg.slip_deadband_mps if self.slip_band_mps is None else float(self.slip_band_mps)


@dataclass
class SolveResult:
    """Outcome of one solve: blocked inputs U (Nc, 4), predicted states X (N+1, 10), status.

    ``info`` carries ``qp_status``, the step size ``alpha``, the merit values and ``safeguard``: counts
    per reason for this solve (``backtrack``, ``step_rejected``, ``diverged_nonfinite``, ``diverged_far``,
    ``diverged_slip``, ``cost_growth``).
    """

    U: np.ndarray
    X: np.ndarray
    ok: bool
    status: str
    iterations: int = 1
    info: dict = field(default_factory=dict)


def _clip(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """np.clip(x, lo, hi) for scalar bounds without np.clip's dispatch (about 8 us against 2 us)."""
    return np.minimum(np.maximum(x, lo), hi)


def block_index(cfg: ControllerConfig) -> np.ndarray:
    """(N,) index of the input block used at each prediction step (held after Nc)."""
    return np.minimum(np.arange(cfg.np_steps), cfg.nc_steps - 1)


def weights(cfg: ControllerConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """(Q diag (3,), S diag (3,), R scalar) in the normalised units of ControllerConfig.

    Q = diag(1.0, 10.0) of the paper: the first weight applies to both position errors, the second to
    the yaw error (docs/controller.md).
    """
    q = np.array(
        [
            cfg.q_pos / cfg.pos_scale_m**2,
            cfg.q_pos / cfg.pos_scale_m**2,
            cfg.q_yaw / cfg.yaw_scale_rad**2,
        ]
    )
    return q, cfg.s_factor * q, cfg.r_u / cfg.torque_scale_nm**2


def state_scales(cfg: ControllerConfig, params: RobotParams) -> np.ndarray:
    """(10,) scale of each state for residual norms: position, yaw, velocity (slip scale), yaw rate
    (slip scale / 1 m), wheel speed (slip scale / R)."""
    v = cfg.slip_scale_mps
    w = v / params.wheel_radius_m
    return np.array([cfg.pos_scale_m, cfg.pos_scale_m, cfg.yaw_scale_rad, v, v, v, w, w, w, w])


def slip_velocity_rows(p: np.ndarray, params: RobotParams) -> np.ndarray:
    """(n, 4, 10) matrices C with C x = omega_i R - v_wx,i per wheel (longitudinal slip velocity, m/s).

    v_wx,i = cos(delta_i) (vx - y_i r) + sin(delta_i) (vy + x_i r) (eq 4 contact velocity in the wheel
    frame): linear in the state for given stage parameters p (n, 6).
    """
    n = p.shape[0]
    C = np.zeros((n, N_U, N_X))
    half_l = 0.5 * params.wheelbase_m
    for i, (sx, sy) in enumerate(_WHEEL_SIGNS):
        xi, yi = sx * half_l, sy * 0.5 * p[:, 4]
        c, s = np.cos(p[:, i]), np.sin(p[:, i])
        C[:, i, 3] = -c
        C[:, i, 4] = -s
        C[:, i, 5] = c * yi - s * xi
        C[:, i, 6 + i] = params.wheel_radius_m
    return C


def _slip_rows_sx(p: ca.SX, params: RobotParams) -> ca.SX:
    """Symbolic (4, 10) slip-velocity rows, as ``slip_velocity_rows`` for one stage."""
    C = ca.SX(N_U, N_X)
    half_l = 0.5 * params.wheelbase_m
    for i, (sx, sy) in enumerate(_WHEEL_SIGNS):
        xi, yi = sx * half_l, sy * 0.5 * p[4]
        c, s = ca.cos(p[i]), ca.sin(p[i])
        C[i, 3] = -c
        C[i, 4] = -s
        C[i, 5] = c * yi - s * xi
        C[i, 6 + i] = params.wheel_radius_m
    return C


def _ad_sparsity() -> list[tuple[int, int]]:
    """Structural non-zeros of dF/dx = (I - hA)^-1: X, Y do not act on the dynamics and the body and
    wheel states do not depend on the pose, so the inverse is block upper triangular (75 of 100)."""
    nz = [(0, 0), (1, 1)]
    nz += [(i, j) for i in (0, 1) for j in range(2, N_X)]
    nz += [(2, j) for j in range(2, N_X)]
    nz += [(i, j) for i in range(3, N_X) for j in range(3, N_X)]
    return nz


CHUNK = 5
"""Stages per chunk of the compiled forward accumulation (``RtiFunctions``)."""


def _accumulation_step(
    w: int, kind: str, st: ca.SX, Ad: ca.SX, pk: ca.SX, params: RobotParams
) -> ca.Function:
    """One stage of the forward condensing over w input columns (SX, straight-line code).

    acc = [vec(G_k) (10 x w); g_k] -> [vec(G_{k+1}); g_{k+1}] with G_{k+1} = Ad G_k + Bd E_k and
    g_{k+1} = Ad g_k + c_k, and [r (7); xz (10); q (10)]: the weighted residuals at dU = 0, the state
    X_{k+1} + g_{k+1} and q = dJ/dx / 2 (for the merit's multipliers). The Gauss-Newton rows are formed
    from G in numpy (RtiSolver): the slip rows are zero inside the dead band, which is the usual case.
    ``kind``: "enter" (the stage's block is given by the one-hot eb), "hold" (the last block: the held
    input after Nc, no eb needed) or "gap" (beyond the cut horizon: only g and xz, G kept, r = q = 0).
    """
    nblk = w // N_U
    Gm = ca.SX.sym("G", N_X, w)
    gv = ca.SX.sym("g", N_X)
    xl = ca.SX.sym("xl", N_X)  # linearisation point X_{k+1}
    eb = ca.SX.sym("eb", 1, nblk)  # one-hot block of the stage
    xr = ca.SX.sym("xr", 3)
    wq = ca.SX.sym("wq", 3)
    ws = ca.SX.sym("ws")
    db = ca.SX.sym("db")
    Bd = st[:, 1 + N_X :]
    c = st[:, 0] - xl
    gn = ca.mtimes(Ad, gv) + c
    xz = xl + gn
    if kind == "gap":
        Gn, rk, qk = Gm, ca.SX.zeros(N_ROWS), ca.SX.zeros(N_X)
    else:
        if kind == "enter":
            Gn = ca.mtimes(Ad, Gm) + ca.kron(eb, Bd)
        else:
            Gn = ca.mtimes(Ad, Gm)
            Gn[:, w - N_U :] += Bd
        C = _slip_rows_sx(pk, params)
        s = ca.mtimes(C, xz)
        act = ca.fabs(s) > db
        rs = ca.if_else(act, s - ca.sign(s) * db, 0.0)
        wsa = ws * act
        rk = ca.vertcat(wq * (xz[:3] - xr), wsa * rs)
        qk = ca.vertcat(wq**2 * (xz[:3] - xr), ca.SX.zeros(N_X - 3)) + ca.mtimes(C.T, wsa**2 * rs)
    return ca.Function(
        f"hil_rti_step_{w}_{kind}",
        [ca.vertcat(ca.vec(Gm), gv), ca.vertcat(ca.vec(st), xl, eb.T, pk, xr, wq, ws, db)],
        [ca.vertcat(ca.vec(Gn), gn), ca.vertcat(rk, xz, qk)],
    )


class PredictionModel:
    """Implicit-Euler prediction model and its C-generated functions, built once per (params, surface, cfg).

    Functions (CasADi; ``compile=True`` C-generates and builds them with gcc, hil_gateway.model.compiled):
        ``residual(z, x, u, p)``: G = z - x - h f(z, u, p) (the implicit-Euler equation).
        ``stage(x, z, u, p)``: [z - M^-1 G | M^-1 | M^-1 h B] at the guess z of x_{k+1}: one Newton step
            on G and the exact sensitivities (10, 15).
        ``guess_step(x, u, p)``: ``guess_substeps`` linearly-implicit Euler sub-steps of h / substeps: an
            accurate explicit integration, used only to make initial guesses (cold start, the new last
            node of the shifted trajectory); the RTI then solves G = 0 by its Newton steps.
        ``rollout``: ``guess_step`` accumulated over the N stages (one call).
        ``step(x, u, p)``: F(x, u, p), G = 0 solved to 1e-12 by Newton (tests, reference).
    """

    def __init__(self, params: RobotParams, surface: str, cfg: ControllerConfig, compile: bool = True):
        self.cfg = cfg
        self.params = params
        self.h = h = cfg.dt_s
        self.compile = compile
        x = ca.SX.sym("x", N_X)
        u = ca.SX.sym("u", N_U)
        p = ca.SX.sym("p", N_P)
        z = ca.SX.sym("z", N_X)
        f_x = continuous_dynamics(x, u, p, params, surface, smooth=True)
        A_x = ca.jacobian(f_x, x)
        self.f = ca.Function("hil_f", [x, u, p], [f_x])
        fz = ca.substitute(f_x, x, z)
        Az = ca.substitute(A_x, x, z)
        Bz = ca.substitute(ca.jacobian(f_x, u), x, z)
        G = z - x - h * fz
        M = ca.SX.eye(N_X) - h * Az
        sol = block_solve.solve(M, ca.horzcat(G, ca.SX.eye(N_X), h * Bz))
        self.residual = ca.Function("hil_be_residual", [z, x, u, p], [G])
        self.stage = ca.Function(
            "hil_be_stage", [x, z, u, p], [ca.densify(ca.horzcat(z - sol[:, 0], sol[:, 1:]))]
        )
        ns = max(1, int(cfg.guess_substeps))
        xk = x
        for _ in range(ns):
            fk = ca.substitute(f_x, x, xk)
            Mk = ca.SX.eye(N_X) - (h / ns) * ca.substitute(A_x, x, xk)
            xk = xk + block_solve.solve(Mk, (h / ns) * fk)
        self.guess_step = ca.Function("hil_guess_step", [x, u, p], [xk])
        rollout = self.guess_step.mapaccum(f"hil_rollout_{cfg.np_steps}", cfg.np_steps)
        self.rollout_fn, self.build = compile_function(rollout, compile)
        self._rollout = BufferedFunction(self.rollout_fn)
        tail = ca.Function("hil_guess_tail", [x, u, p], [xk])
        self.tail_fn, _ = compile_function(tail, compile)
        self._tail = BufferedFunction(self.tail_fn)
        self._rf = ca.rootfinder(
            "hil_be_newton",
            "newton",
            ca.Function("be_res", [z, ca.vertcat(x, u, p)], [G]),
            {"abstol": 1e-12, "max_iter": 100, "error_on_fail": False},
        )
        self.scales = state_scales(cfg, params)

    def step(
        self, x: np.ndarray, u: np.ndarray, p: np.ndarray, guess: np.ndarray | None = None
    ) -> np.ndarray:
        """F(x, u, p): the implicit-Euler step solved by Newton from ``guess`` (default: the sub-stepped
        explicit guess); raises RuntimeError if G = 0 is not met within 1e-9 (scaled)."""
        z0 = self.guess(x, u, p) if guess is None else np.asarray(guess, float)
        z = np.asarray(self._rf(z0, np.concatenate([x, u, p]))).ravel()
        r = np.asarray(self.residual(z, x, u, p)).ravel() / self.scales
        if not (np.all(np.isfinite(z)) and np.max(np.abs(r)) < 1e-9):
            raise RuntimeError(f"implicit Euler step not solved (scaled residual {np.max(np.abs(r)):.3g})")
        return z

    def sensitivities(self, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, ...]:
        """(F, dF/dx (10, 10), dF/du (10, 4)): the exact step and its exact derivatives (IFT at z = F)."""
        z = self.step(x, u, p)
        out = np.asarray(self.stage(x, z, u, p))
        return z, out[:, 1 : 1 + N_X], out[:, 1 + N_X :]

    def guess(self, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The sub-stepped explicit guess of x_{k+1} (not the implicit-Euler solution)."""
        (out,) = self._tail.call(x, u, p)
        return out.ravel().copy()

    def rollout(self, x0: np.ndarray, U: np.ndarray, P: np.ndarray) -> np.ndarray:
        """States (N+1, 10) of the guess integrator under the blocked inputs U (Nc, 4), one call."""
        idx = block_index(self.cfg)
        (out,) = self._rollout.call(x0, U[idx].T, P.T)
        return np.vstack([x0, out.T])


class RtiFunctions:
    """The C-generated per-cycle functions of the RTI: linearisation and condensing, and the merit.

    ``lin(X, Us, P, Xr, Wq, Ws, db, tail, n_eff)`` with X (10, N+1) the linearisation points (X[:, 0]
    = x0), Us (4, N) stage inputs, P (6, N), Xr (3, N) the target at k = 1..N, Wq (3, N) square roots
    of the output weights (0 beyond the cut, Q + S at N_eff), Ws (1, N) square roots of the slip weight,
    db the slip dead band (m/s), tail (0/1: replace X[:, N] by the guess step from X[:, N-1]) and n_eff
    the cut horizon returns

    - ``R`` (27, N): column k = [r_{k+1} (7): weighted residuals (outputs, slip beyond the dead band)
      at dU = 0; xz_{k+1} (10) = X_{k+1} + g_{k+1}; q_{k+1} (10) = dJ/dx / 2],
    - ``X`` (10, N+1): the linearisation points used (tail replaced if asked, x_1 from Newton on the
      first stage if that lowers its residual),
    - ``Mu`` (10, N): the merit's penalty weights (1.5 x the gap multiplier estimates from a backward
      adjoint pass, floored per state),
    - ``M0`` (2, 1): cost and gap penalty at X,
    - then one output per chunk of stages (``chunks``: s0, s1, width w), (10 w + 10, s1 - s0): column
      k - s0 = [vec(dx_{k+1}/dU) (10 x w, column-major: the chunk's w first inputs; the others do not
      act yet); g_{k+1}]. Joining them into one padded (10 nb + 10, N) output cost more than all the
      rest of the condensing (copies of 72k entries), so ``sensitivities`` gives numpy views of them.

    Condensing (forward, one accumulation over the stages in C, in chunks of CHUNK stages as wide as
    the input blocks acting in them; chunks beyond the cut only propagate g)::

        dx_{k+1} = Ad_k dx_k + Bd_k E_k dU + c_k,   c_k = (z_k - M_k^-1 G_k) - z_k,   dx_0 = 0

    so that x_{k+1} = X_{k+1} + g_{k+1} + G_{k+1} dU (g: the Newton step on the gaps). The numpy side
    (``RtiSolver``) forms the Gauss-Newton rows from G (outputs always, slip rows only where the slip
    leaves the dead band), one numpy call per chunk, and J'J, J'r with one BLAS call each.

    ``merit(X0, dX, alpha, Us, P, Xr, Wq, Ws, db, Mu)`` returns (5, 1) at X0 + alpha dX: the cost, the
    gap penalty sum mu'|G_k|, and for the plan checks the largest distance to the target, speed (body
    or rim) and |slip velocity| over the cut horizon.
    """

    def __init__(self, model: PredictionModel, cfg: ControllerConfig):
        N, Nc, nb = cfg.np_steps, cfg.nc_steps, cfg.nc_steps * N_U
        params = model.params
        idx = block_index(cfg)
        pk = ca.SX.sym("pk", N_P)
        st = ca.SX.sym("st", N_X, 1 + N_X + N_U)  # [Fhat | Ad | Bd] of the stage
        Ad = ca.SX(N_X, N_X)
        for i, j in _ad_sparsity():
            Ad[i, j] = st[i, 1 + j]
        steps: dict[tuple[int, str], ca.Function] = {}

        def step_fn(w: int, kind: str) -> ca.Function:
            if (w, kind) not in steps:
                steps[w, kind] = _accumulation_step(w, kind, st, Ad, pk, params)
            return steps[w, kind]

        # backward (adjoint) pass for the merit's penalty weights: lambda_k = q_k + Ad_k' lambda_{k+1};
        # nu_k = Ad_k' lambda_{k+1} is the multiplier of the gap G_k (dG_k/dx_{k+1} = M_k = Ad_k^-1)
        lam = ca.SX.sym("lam", N_X)
        qb = ca.SX.sym("qb", N_X)
        nu = ca.mtimes(Ad.T, lam)
        bstep = ca.Function("hil_rti_adj_step", [lam, ca.vertcat(ca.vec(st), qb)], [qb + nu, nu])
        baccum = bstep.mapaccum("hil_rti_adj", N)
        # ---- the MX function of one cycle -------------------------------------------------------------
        X = ca.MX.sym("X", N_X, N + 1)
        Us = ca.MX.sym("Us", N_U, N)
        P = ca.MX.sym("P", N_P, N)
        Xr = ca.MX.sym("Xr", 3, N)
        Wq = ca.MX.sym("Wq", 3, N)
        Ws = ca.MX.sym("Ws", 1, N)
        dbm = ca.MX.sym("db")
        tail = ca.MX.sym("tail")
        xt = model.guess_step(X[:, N - 1], Us[:, N - 1], P[:, N - 1])
        xN = ca.if_else(tail > 0.5, xt, X[:, N])
        # first stage solved by Newton from the measured state (kept only if it lowers the residual): a
        # noisy x0 (body velocity vs wheel speeds) puts the stiff slip modes of stage 0 into the tire's
        # non-linear range, where one Newton step leaves a large gap; the later nodes then move smoothly
        z1 = X[:, 1]
        for _ in range(cfg.first_stage_newton):
            z1 = model.stage(X[:, 0], z1, Us[:, 0], P[:, 0])[:, 0]
        inv_s = ca.DM(1.0 / model.scales)
        r_old = ca.sumsqr(model.residual(X[:, 1], X[:, 0], Us[:, 0], P[:, 0]) * inv_s)
        r_new = ca.sumsqr(model.residual(z1, X[:, 0], Us[:, 0], P[:, 0]) * inv_s)
        x1 = ca.if_else(r_new < r_old, z1, X[:, 1])
        Xu = ca.horzcat(X[:, :1], x1, X[:, 2:N], xN) if N > 1 else ca.horzcat(X[:, :1], xN)
        stage_map = model.stage.map(N, "serial")
        S = stage_map(Xu[:, :N], Xu[:, 1:], Us, P)  # (10, 15 N)
        Sv = ca.reshape(S, N_X * (1 + N_X + N_U), N)  # column k = vec of stage k's block
        E = np.zeros((Nc, N))
        E[idx, np.arange(N)] = 1.0
        # forward accumulation in chunks of CHUNK stages: a chunk is as wide as the input blocks acting
        # in it (the first Nc stages need fewer columns), and a chunk wholly beyond the cut horizon only
        # propagates the gaps (eq 13: the cut saves condensing work)
        nem = ca.MX.sym("n_eff")
        acc = ca.MX.zeros(N_X * N_U + N_X, 1)  # [vec(G) (10 x w); g]
        w_prev = N_U
        Gparts, Rparts = [], []
        self.chunks: list[tuple[int, int, int]] = []
        # chunk widths rounded up to thirds of nb: fewer distinct step functions (the generated C and its
        # build time grow with each), for about 5 % more work than exact widths
        quantum = N_U * max(1, -(-Nc // 3))
        for s0 in range(0, N, CHUNK):
            s1 = min(s0 + CHUNK, N)
            w = min(nb, -(-N_U * (int(idx[s1 - 1]) + 1) // quantum) * quantum)
            if w > w_prev:  # widen G with the zero columns of the blocks entering this chunk
                acc = ca.vertcat(acc[: N_X * w_prev], ca.MX.zeros(N_X * (w - w_prev), 1), acc[N_X * w_prev :])
            Dj = ca.vertcat(
                Sv[:, s0:s1],
                Xu[:, s0 + 1 : s1 + 1],
                ca.DM(E[: w // N_U, s0:s1]),
                P[:, s0:s1],
                Xr[:, s0:s1],
                Wq[:, s0:s1],
                Ws[:, s0:s1],
                ca.repmat(dbm, 1, s1 - s0),
            )
            kind = "hold" if s0 >= Nc - 1 else "enter"
            fa = step_fn(w, kind).mapaccum(f"hil_rti_acc_{w}_{kind}_{s1 - s0}", s1 - s0)
            fb = step_fn(w, "gap").mapaccum(f"hil_rti_gap_{w}_{s1 - s0}", s1 - s0)
            chunk = ca.Function.if_else(f"hil_rti_chunk_{s0}", fa, fb)
            Ga, Ra = chunk(s0 < nem, acc, Dj)
            acc = Ga[:, -1]
            w_prev = w
            Gparts.append(Ga)  # an output of its own: padding and joining 72k entries cost more than the rest
            Rparts.append(Ra)
            self.chunks.append((s0, s1, w))
        Rout = ca.horzcat(*Rparts)
        Q = Rout[N_ROWS + N_X :, :]  # q_1..q_N
        rev = list(range(N - 1, -1, -1))
        Qb = ca.horzcat(ca.MX.zeros(N_X, 1), Q[:, : N - 1])  # q_i for stage i = 0..N-1 (q_0 = 0)
        _, Nu = baccum(Q[:, N - 1], ca.vertcat(Sv, Qb)[:, rev])
        Nu = Nu[:, rev]  # nu_0..nu_{N-1}
        # ---- merit: |gaps| and stage cost at a trial point (and at the linearisation point, in lin) ---
        x = ca.SX.sym("x", N_X)
        z = ca.SX.sym("z", N_X)
        u = ca.SX.sym("u", N_U)
        xr = ca.SX.sym("xr", 3)
        wq = ca.SX.sym("wq", 3)
        ws = ca.SX.sym("ws")
        db = ca.SX.sym("db")
        Gk = model.residual(z, x, u, pk)
        gap = ca.fabs(Gk)
        sz = ca.mtimes(_slip_rows_sx(pk, params), z)
        ex = ca.fmax(ca.fabs(sz) - db, 0.0)
        cost = ca.sumsqr(wq * (z[:3] - xr)) + ws**2 * ca.sumsqr(ex)
        # plan checks: distance to the reference, body and rim speed, slip velocity
        dist = ca.sqrt(ca.sumsqr(z[:2] - xr[:2]))
        speed = ca.fmax(ca.sqrt(ca.sumsqr(z[3:5])), ca.mmax(ca.fabs(z[6:])) * params.wheel_radius_m)
        chk = ca.vertcat(dist, speed, ca.mmax(ca.fabs(sz)))
        mstage = ca.Function("hil_merit_stage", [x, z, u, pk, xr, wq, ws, db], [ca.vertcat(gap, cost, chk)])
        mmap = mstage.map(N, "serial")
        # exact-penalty weights from the gap multipliers (q is half the cost gradient), floored per state
        Mu = cfg.merit_multiplier_factor * 2.0 * ca.fabs(Nu) + ca.repmat(
            ca.DM(cfg.merit_gap_weight / model.scales), 1, N
        )
        mask = Wq[0, :] > 0  # stages inside the cut horizon

        def merit_terms(Xm, Um):
            m = mmap(Xm[:, :N], Xm[:, 1:], Um, P, Xr, Wq, Ws, ca.repmat(dbm, 1, N))
            return ca.sum2(mask * m[N_X, :]), ca.sum2(mask * ca.sum1(Mu * m[:N_X, :]))

        J0, pen0 = merit_terms(Xu, Us)
        X0m = ca.MX.sym("X0", N_X, N + 1)
        dXm = ca.MX.sym("dX", N_X, N + 1)
        am = ca.MX.sym("alpha")
        Mum = ca.MX.sym("Mu", N_X, N)
        m_t = mmap(
            X0m[:, :N] + am * dXm[:, :N],
            X0m[:, 1:] + am * dXm[:, 1:],
            Us,
            P,
            Xr,
            Wq,
            Ws,
            ca.repmat(dbm, 1, N),
        )
        # [cost, gap penalty, max distance to the reference, max speed, max |slip velocity|] (cut horizon)
        mer = ca.Function(
            f"hil_rti_merit_{N}",
            [X0m, dXm, am, Us, P, Xr, Wq, Ws, dbm, Mum],
            [
                ca.vertcat(
                    ca.sum2(mask * m_t[N_X, :]),
                    ca.sum2(mask * ca.sum1(Mum * m_t[:N_X, :])),
                    ca.mmax(mask * m_t[N_X + 1, :]),
                    ca.mmax(mask * m_t[N_X + 2, :]),
                    ca.mmax(mask * m_t[N_X + 3, :]),
                )
            ],
        )
        name = f"hil_rti_lin_{N}_{Nc}"
        lin = ca.Function(
            name, [X, Us, P, Xr, Wq, Ws, dbm, tail, nem], [Rout, Xu, Mu, ca.vertcat(J0, pen0), *Gparts]
        )
        self.lin_fn, self.build = compile_function(lin, model.compile)
        self.lin = BufferedFunction(self.lin_fn)
        self.np_steps, self.nb = N, nb
        self._views: dict[tuple[int, int], list[tuple[int, np.ndarray]]] = {}
        self.merit_fn, _ = compile_function(mer, model.compile)
        self.merit = BufferedFunction(self.merit_fn)

    def sensitivities(self, n_eff: int, nbe: int) -> list[tuple[int, np.ndarray]]:
        """(s0, G) per chunk of the latest ``lin`` call's outputs that starts inside the cut horizon
        ``n_eff``: G a view (k1 - s0, w, 10) with [k - s0, j, i] = dx_{k+1,i}/dU_j for the chunk's stages
        k < k1 = min(s1, n_eff) and its first w = min(chunk width, nbe) inputs (the inputs beyond the
        width: 0). Cached per (n_eff, nbe): the output buffers do not move."""
        views = self._views.get((n_eff, nbe))
        if views is None:
            views = self._views[n_eff, nbe] = []
            for (s0, s1, w), Gc in zip(self.chunks, self.lin.outputs[4:], strict=True):
                if s0 >= n_eff:
                    break
                G, _ = _chunk_views(Gc, w)
                views.append((s0, G[: min(s1, n_eff) - s0, :nbe, :]))
        return views

    def dense_sensitivities(self, chunks: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(G (N, nb, 10) with [k, j, i] = dx_{k+1,i}/dU_j, g (N, 10)) assembled from ``lin``'s chunk
        outputs (tests and inspection; the solver reads the chunks)."""
        G = np.zeros((self.np_steps, self.nb, N_X))
        g = np.zeros((self.np_steps, N_X))
        for (s0, s1, w), Gc in zip(self.chunks, chunks, strict=True):
            G[s0:s1, :w], g[s0:s1] = _chunk_views(Gc, w)
        return G, g


def _chunk_views(Gc: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Views of one chunk output of ``RtiFunctions.lin`` ((10 w + 10, stages), column-major blocks): G
    (stages, w, 10) with [k, j, i] = dx_{k+1,i}/dU_j, and g (stages, 10)."""
    rows = Gc.T
    return rows[:, : N_X * w].reshape(rows.shape[0], w, N_X), rows[:, N_X * w :]


def _no_clock() -> float:
    """The clock of ``RtiSolver`` when its phases are not timed."""
    return 0.0


class RtiSolver:
    """Real-time iteration with a condensed dense QP in the blocked inputs and a safeguard.

    One cycle (``_iterate``): linearise at the shifted previous trajectory and condense (one compiled
    call), H = J'J + R + input-rate terms, QP, then the safeguard:

    - step-size control: the full step (alpha = 1) is accepted if the merit phi = J + sum_k mu_k'|G_k|
      (J the cost, G_k the implicit-Euler gaps, mu_k above the gap multipliers from the adjoint pass,
      floored by ``merit_gap_weight`` per state scale) decreases by at least eta alpha times the
      decrease the QP model predicts (Armijo), or if the gap penalty is below ``merit_gap_tol``;
      otherwise alpha is halved
      up to ``max_backtracks`` times (``backtrack`` counted); if no alpha passes, the smallest is kept
      (``min_step``) and the plan checks decide; a merit that is non-finite at every alpha rejects the
      step (``step_rejected``, a diverging plan);
    - plan checks on the accepted trajectory: non-finite (``diverged_nonfinite``), a predicted pose more
      than ``diverge_pos_m`` further from the reference than the measured one or a speed beyond
      ``diverge_speed_mps`` (``diverged_far``), a slip velocity beyond ``diverge_slip_mps``
      (``diverged_slip``), the cost growing by ``cost_growth_factor`` for ``cost_growth_cycles`` cycles
      in a row (``cost_growth``).

    A diverging plan returns ok = False with the reason; the controller then re-initialises from a safe
    guess and, if that fails too, applies its fallback (controller.EventMpcController).
    """

    def __init__(self, model: PredictionModel, cfg: ControllerConfig):
        self.model = model
        self.cfg = cfg
        self.fns = RtiFunctions(model, cfg)
        self.nb = cfg.nc_steps * N_U
        self.idx = block_index(cfg)
        self.q, self.s, self.r = weights(cfg)
        self.w_slip = cfg.slip_weight / cfg.slip_scale_mps**2
        self.w_du = cfg.du_weight / cfg.du_scale_nm**2
        self._du_cache: dict[int, np.ndarray] = {}
        self._counts_cache: dict[int, np.ndarray] = {}
        self._weights_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._hess_cache: dict[tuple, np.ndarray] = {}
        self._rows_cache: dict[tuple[int, int], tuple[np.ndarray, list]] = {}
        self._cost_growth_run = 0
        self._last_cost: float | None = None
        # True: each iteration's info gets "time_ms" (linearisation, assembly, QP, safeguard; profiling).
        # Off by default: five clock reads a step are five system calls in User-Mode Linux
        self.time_phases = False
        opts: dict = {"print_time": False}
        if cfg.qp_solver == "qpoases":
            opts.update(printLevel="none", sparse=False)
        elif cfg.qp_solver == "qrqp":
            opts.update(print_iter=False, print_header=False)
        self.qp = ca.conic(
            "rti_qp",
            cfg.qp_solver,
            {"h": ca.Sparsity.dense(self.nb, self.nb), "a": ca.Sparsity(0, self.nb)},
            opts,
        )

    def reset(self) -> None:
        """Forget the cycle-to-cycle state of the safeguard (cold start)."""
        self._cost_growth_run = 0
        self._last_cost = None

    def solve(self, data: StageData, Ubar: np.ndarray, Xbar: np.ndarray, iterations: int = 1) -> SolveResult:
        """RTI step(s) from the guess (Ubar (Nc, 4), Xbar (N+1, 10)); never raises on numerical trouble.

        The first iteration replaces the guess's last node by the guess step from the one before (the
        shifted trajectory repeats its last node); later iterations keep their own iterates.
        """
        res = None
        counts: dict[str, int] = {}
        for it in range(iterations):
            res = self._iterate(data, Ubar, Xbar, tail=(it == 0), final=(it == iterations - 1))
            for k, v in res.info.get("safeguard", {}).items():
                counts[k] = counts.get(k, 0) + v
            if not res.ok:
                break
            Ubar, Xbar = res.U, res.X
        assert res is not None
        res.iterations = it + 1
        res.info["safeguard"] = counts
        return res

    # ---- pieces --------------------------------------------------------------------------------------
    def _weights(self, ne: int) -> tuple[np.ndarray, np.ndarray]:
        """(Wq (3, N), Ws (1, N)): square roots of the stage weights at k = 1..N (cut at ne), cached."""
        w = self._weights_cache.get(ne)
        if w is None:
            w = self._weights_cache[ne] = self._make_weights(ne)
        return w

    def _rows(self, ne: int, nbe: int) -> tuple[np.ndarray, list[tuple[np.ndarray, ...]]]:
        """The output rows of the Gauss-Newton Jacobian: a reused zeroed (ne, 3, nbe) buffer and, per
        chunk, the views (sqrt Q (k, 3, 1), dx_{k+1,:3}/dU (k, 3, w), the buffer's rows (k, 3, w)) whose
        product each linearisation writes (the columns a chunk does not reach stay 0); cached per cut."""
        rows = self._rows_cache.get((ne, nbe))
        if rows is None:
            buf = np.zeros((ne, 3, nbe))
            Wq, _ = self._weights(ne)
            plan = []
            for s0, G in self.fns.sensitivities(ne, nbe):
                k1, w = s0 + G.shape[0], G.shape[1]
                plan.append((Wq[:, s0:k1].T[:, :, None], G[:, :, :3].transpose(0, 2, 1), buf[s0:k1, :, :w]))
            rows = self._rows_cache[ne, nbe] = (buf, plan)
        return rows

    def _make_weights(self, ne: int) -> tuple[np.ndarray, np.ndarray]:
        N = self.cfg.np_steps
        W = np.zeros((3, N))
        W[:, :ne] = self.q[:, None]
        W[:, ne - 1] += self.s
        Ws = np.zeros((1, N))
        Ws[0, :ne] = self.w_slip
        return np.sqrt(W), np.sqrt(Ws)

    def _input_hessian(self, nbe: int, ne: int, with_prev: bool) -> np.ndarray:
        """(nbe, nbe) Hessian of the R and input-rate terms (constant for given cut and u_prev presence):
        R counts on the diagonal, w_du D'D; without a previous command no rate term on the first block."""
        key = (nbe, ne, with_prev)
        H = self._hess_cache.get(key)
        if H is None:
            H = np.diag(np.repeat(self._counts(ne) * self.r, N_U))
            if self.w_du > 0.0:
                H = H + self.w_du * self._du_matrix(nbe)
                if not with_prev:
                    H[:N_U, :N_U] -= self.w_du * np.eye(N_U)
            self._hess_cache[key] = H
        return H

    def _du_matrix(self, nbe: int) -> np.ndarray:
        """D'D of the block differences U_b - U_{b-1}, b = 0..nbe/4-1 (U_{-1} fixed), (nbe, nbe)."""
        D = self._du_cache.get(nbe)
        if D is None:
            nblk = nbe // N_U
            Dm = np.eye(nblk) - np.eye(nblk, k=-1)
            D = np.kron(Dm.T @ Dm, np.eye(N_U))
            self._du_cache[nbe] = D
        return D

    def _counts(self, ne: int) -> np.ndarray:
        """(active blocks,) number of stages k < ne that use each input block."""
        c = self._counts_cache.get(ne)
        if c is None:
            nblk = int(self.idx[ne - 1]) + 1
            c = np.bincount(self.idx[:ne], minlength=self.cfg.nc_steps)[:nblk].astype(float)
            self._counts_cache[ne] = c
        return c

    def _input_cost(self, U: np.ndarray, ne: int, u_prev: np.ndarray | None) -> float:
        """R and input-rate cost of the blocked inputs U (Nc, 4) over the cut horizon."""
        counts = self._counts(ne)
        Ua = U[: len(counts)]
        c = self.r * float(counts @ np.einsum("ij,ij->i", Ua, Ua))
        if self.w_du > 0.0:
            d = Ua[1:] - Ua[:-1]
            c += self.w_du * float(np.vdot(d, d))
            if u_prev is not None:
                d0 = Ua[0] - u_prev
                c += self.w_du * float(d0 @ d0)
        return c

    def _merit(self, Xlin, dX, alpha, U, data: StageData, Wq, Ws, Mu) -> tuple[float, float, np.ndarray]:
        """(cost J, penalty sum_k mu_k' |G_k|, [max distance to the reference m, max speed m/s, max |slip
        velocity| m/s]) at the trial point (Xlin + alpha dX, U (Nc, 4)) over the cut horizon."""
        (m,) = self.fns.merit.call(
            Xlin.T,
            dX.T,
            alpha,
            U[self.idx].T,
            data.p.T,
            data.x_ref[1:].T,
            Wq,
            Ws,
            data.band_mps(self.cfg),
            Mu,
        )
        m = m.ravel()
        return float(m[0]) + self._input_cost(U, data.n_eff, data.u_prev), float(m[1]), m[2:].copy()

    def _qp(self, H: np.ndarray, grad: np.ndarray, lb: np.ndarray, ub: np.ndarray):
        """min 1/2 dU' H dU + grad' dU, lb <= dU <= ub, over the first len(grad) inputs: (dU or None, status).

        Fast exact path: if the unconstrained minimiser lies within the bounds it is the QP's solution;
        otherwise the dense active-set solver runs (idle inputs padded with dU = 0).
        """
        n = len(grad)
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(grad))):
            return None, "non-finite QP data"
        try:  # H = J' W J + diag(R) is positive definite
            dU = -np.linalg.solve(H, grad)
            if np.all(dU >= lb[:n] - 1e-9) and np.all(dU <= ub[:n] + 1e-9):
                return dU, "unconstrained"
        except np.linalg.LinAlgError:
            pass
        Hf = np.eye(self.nb)
        Hf[:n, :n] = H
        gf = np.zeros(self.nb)
        gf[:n] = grad
        try:
            sol = self.qp(h=Hf, g=gf, lbx=np.minimum(lb, 0.0), ubx=np.maximum(ub, 0.0))
        except RuntimeError as e:  # casadi raises on internal solver errors
            return None, f"qp error: {e}"
        st = self.qp.stats()
        if not st["success"]:
            return None, str(st.get("return_status", "qp not solved"))
        return np.asarray(sol["x"]).ravel()[:n], f"{self.cfg.qp_solver}"

    def _check_plan(self, X: np.ndarray, data: StageData, chk: np.ndarray) -> str:
        """'' if the plan X (N+1, 10) is sane over the cut horizon, else the divergence reason; ``chk`` is
        the merit function's [max distance to the reference, max speed, max |slip velocity|] of X."""
        cfg = self.cfg
        if not (np.all(np.isfinite(X[: data.n_eff + 1])) and np.all(np.isfinite(chk))):
            return "diverged_nonfinite"
        d0 = math.hypot(data.x0[0] - data.x_ref[0, 0], data.x0[1] - data.x_ref[0, 1])
        if chk[0] > d0 + cfg.diverge_pos_m or chk[1] > cfg.diverge_speed_mps:
            return "diverged_far"
        if chk[2] > cfg.diverge_slip_mps:
            return "diverged_slip"
        return ""

    def _linearise(self, data: StageData, Ubar: np.ndarray, Xbar: np.ndarray, tail: bool):
        """One call of the compiled linearisation and condensing; the Gauss-Newton rows in numpy.

        Returns (Xlin (N+1, 10) the points used, Xz = Xlin + g, Gs the sensitivities of the stages
        inside the cut (``RtiFunctions.sensitivities``), Ja (rows, nbe), ra (rows,), Mu (10, N),
        M0 (2, 1)).
        """
        cfg, idx = self.cfg, self.idx
        ne = data.n_eff
        nbe = int(idx[ne - 1] + 1) * N_U
        Xlin = Xbar.copy()
        Xlin[0] = data.x0
        Wq, Ws = self._weights(ne)
        Ro, Xu, Mu, M0, *_ = self.fns.lin.call(
            Xlin.T, Ubar[idx].T, data.p.T, data.x_ref[1:].T, Wq, Ws, data.band_mps(cfg), float(tail), ne
        )
        Xlin = Xu.T.copy()
        Xz = np.vstack([Xlin[:1], Ro[N_ROWS : N_ROWS + N_X, :].T])  # X + g (dU = 0)
        Gs = self.fns.sensitivities(ne, nbe)
        # Gauss-Newton rows: the outputs (weighted G rows), and the slip rows outside the dead band only
        J3, plan = self._rows(ne, nbe)
        for wq, g3, out in plan:
            np.multiply(wq, g3, out=out)
        Ja = J3.reshape(3 * ne, nbe)
        ra = Ro[:3, :ne].T.reshape(-1)
        rs = Ro[3:N_ROWS, :ne]
        wheel, ks = np.nonzero(rs)
        if len(ks):
            C = slip_velocity_rows(data.p[ks], self.model.params)[np.arange(len(ks)), wheel]  # (n, 10)
            Js = np.zeros((len(ks), nbe))
            for s0, G in Gs:
                sel = np.nonzero((ks >= s0) & (ks < s0 + G.shape[0]))[0]
                if len(sel):
                    kk = ks[sel]
                    Js[sel, : G.shape[1]] = Ws[0, kk, None] * np.einsum("ni,nji->nj", C[sel], G[kk - s0])
            Ja = np.vstack([Ja, Js])
            ra = np.concatenate([ra, rs[wheel, ks]])
        return Xlin, Xz, Gs, Ja, ra, Mu.copy(), M0.copy()

    def _hessian(self, data: StageData, Ubar: np.ndarray, Ja: np.ndarray, ra: np.ndarray):
        """(H, grad) of the condensed QP 1/2 dU' H dU + grad' dU (half the cost's quadratic model)."""
        ne = data.n_eff
        nbe = Ja.shape[1]
        H = Ja.T @ Ja
        grad = Ja.T @ ra
        Hc = self._input_hessian(nbe, ne, data.u_prev is not None)
        H += Hc
        grad += Hc @ Ubar.reshape(-1)[:nbe]
        if data.u_prev is not None and self.w_du > 0.0:
            grad[:N_U] -= self.w_du * np.asarray(data.u_prev, float)
        return H, grad

    def condensed_qp(self, data: StageData, Ubar: np.ndarray, Xbar: np.ndarray) -> tuple[np.ndarray, ...]:
        """(H, grad, Xlin) of the condensed QP at the guess (no tail replacement), for inspection/tests."""
        Xlin, _, _, Ja, ra, _, _ = self._linearise(data, Ubar, Xbar, tail=False)
        H, grad = self._hessian(data, Ubar, Ja, ra)
        return H, grad, Xlin

    def _iterate(
        self, data: StageData, Ubar: np.ndarray, Xbar: np.ndarray, tail: bool, final: bool
    ) -> SolveResult:
        """One Gauss-Newton SQP step with the safeguard, condensed over the first n_eff stages only.

        Blocks whose inputs act only beyond the cut horizon are not QP variables (they keep Ubar).
        """
        cfg, idx = self.cfg, self.idx
        ne = data.n_eff
        nbe = int(idx[ne - 1] + 1) * N_U  # active input variables
        nb = self.nb
        info: dict = {"safeguard": {}}
        sg = info["safeguard"]
        clock = time.perf_counter if self.time_phases else _no_clock
        t0 = clock()
        Xlin, Xz, Gs, Ja, ra, Mu, M0 = self._linearise(data, Ubar, Xbar, tail)
        t1 = clock()
        H, grad = self._hessian(data, Ubar, Ja, ra)
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(grad)) and np.all(np.isfinite(Xz))):
            sg["diverged_nonfinite"] = 1
            return SolveResult(Ubar, Xbar, False, "non-finite linearisation", info=info)
        Wq, Ws = self._weights(ne)
        ub = Ubar.reshape(-1)
        lb, ubd = cfg.u_min_nm - ub, cfg.u_max_nm - ub
        t2 = clock()
        dUe, status = self._qp(H, grad, lb, ubd)
        t3 = clock()
        if self.time_phases:
            info["time_ms"] = {"lin": 1e3 * (t1 - t0), "assemble": 1e3 * (t2 - t1), "qp": 1e3 * (t3 - t2)}
        if dUe is None or not np.all(np.isfinite(dUe)):
            return SolveResult(Ubar, Xbar, False, f"qp failed: {status}", info=info)
        info["qp_status"] = status
        dU = np.zeros(nb)
        dU[:nbe] = dUe
        dX = np.zeros_like(Xlin)
        dX[1:] = Xz[1:] - Xlin[1:]
        for s0, G in Gs:  # + G_k dU, one stacked matmul per chunk
            dX[1 + s0 : 1 + s0 + G.shape[0]] += dUe[: G.shape[1]] @ G
        # ---- safeguard: Armijo backtracking on phi = J + sum mu |G| ----------------------------------
        alpha = 1.0
        if cfg.line_search:
            J0 = float(M0[0, 0]) + self._input_cost(Ubar, ne, data.u_prev)
            th0 = float(M0[1, 0])
            phi0 = J0 + th0
            # the model's prediction at alpha = 1: cost of the QP model, gaps closed
            rm = ra + Ja @ dUe
            m1 = float(rm @ rm) + self._input_cost(Ubar + dU.reshape(Ubar.shape), ne, data.u_prev)
            pred = phi0 - m1
            info.update(pred=pred, model1=m1)
            accepted = False
            for i in range(cfg.max_backtracks + 1):
                alpha = 0.5**i
                Ua = _clip(Ubar + alpha * dU.reshape(Ubar.shape), cfg.u_min_nm, cfg.u_max_nm)
                cost_a, tha, chk = self._merit(Xlin, dX, alpha, Ua, data, Wq, Ws, Mu)
                phia = cost_a + tha
                armijo = phia <= phi0 - cfg.armijo_eta * alpha * max(pred, 0.0)
                if np.isfinite(phia) and (armijo or tha <= cfg.merit_gap_tol):
                    accepted = True
                    break
                if i < cfg.max_backtracks:
                    sg["backtrack"] = sg.get("backtrack", 0) + 1
            if not accepted:  # keep the smallest step tried; the plan checks below decide on it
                if not np.isfinite(phia):
                    sg["step_rejected"] = 1
                    return SolveResult(Ubar, Xbar, False, "diverging plan: step_rejected", info=info)
                sg["min_step"] = 1
            info.update(alpha=alpha, merit0=phi0, merit=phia, gap0=th0, gap=tha)
        else:
            info["alpha"] = 1.0
            U1 = _clip(Ubar + dU.reshape(Ubar.shape), cfg.u_min_nm, cfg.u_max_nm)
            _, _, chk = self._merit(Xlin, dX, 1.0, U1, data, Wq, Ws, Mu)
        if self.time_phases:
            info["time_ms"]["safeguard"] = 1e3 * (clock() - t3)
        U = _clip(ub + alpha * dU, cfg.u_min_nm, cfg.u_max_nm).reshape(cfg.nc_steps, N_U)
        X = Xlin + alpha * dX
        reason = self._check_plan(X, data, chk)
        if not reason and final and cfg.line_search:
            cost = float(info["merit"])
            last = self._last_cost
            grow = last is not None and cost > cfg.cost_growth_factor * max(last, 1.0)
            self._cost_growth_run = self._cost_growth_run + 1 if grow else 0
            self._last_cost = cost
            if self._cost_growth_run >= cfg.cost_growth_cycles:
                reason = "cost_growth"
                self._cost_growth_run = 0
        if reason:
            sg[reason] = 1
            return SolveResult(Ubar, Xbar, False, f"diverging plan: {reason}", info=info)
        return SolveResult(U, X, True, "ok", info=info)


IPOPT_WARM_OPTS = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.mu_init": 1e-6,
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
}
"""IPOPT options of a warm-started solve (the previous cycle's primal and dual solution, shifted): 3.0
iterations per cycle on the bench's trajectory instead of 5.0 (No.1), same tolerance."""


class WarmStartedNlp:
    """An NLP baseline (IPOPT, FATROP) solved to convergence from the controller's guess, warm-started
    with the previous solution's multipliers shifted by one stage. A subclass builds ``nlp`` (cold),
    ``nlp_warm``, the bounds ``lbw``, ``ubw`` and gives ``_problem``, ``_shift_duals`` and ``_solution``."""

    label = "nlp"
    """Prefix of a failed solve's status."""
    nlp: Any
    nlp_warm: Any
    lbw: np.ndarray
    ubw: np.ndarray
    _lam: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        """Forget the multipliers of the previous solution (the next solve starts cold)."""
        self._lam = None

    def solve(self, data: StageData, Ubar: np.ndarray, Xbar: np.ndarray, iterations: int = 1) -> SolveResult:
        """Solve to convergence from the guess; never raises on numerical trouble."""
        del iterations
        pvec, w0 = self._problem(data, Ubar, Xbar)
        if not (np.all(np.isfinite(pvec)) and np.all(np.isfinite(w0))):
            return SolveResult(Ubar, Xbar, False, "non-finite problem data")
        lam, self._lam = self._lam, None
        sol = solve_nlp(self.nlp, self.nlp_warm, lam, w0, pvec, self.lbw, self.ubw)
        if sol.w is None:
            return SolveResult(Ubar, Xbar, False, f"{self.label}{sol.error}", sol.iterations)
        self._lam = self._shift_duals(*sol.duals)
        U, X, info = self._solution(sol)
        return SolveResult(U, X, True, sol.status, sol.iterations, info)

    def _problem(self, data: StageData, Ubar: np.ndarray, Xbar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(parameter vector, initial decision vector) of this solve."""
        raise NotImplementedError

    def _shift_duals(self, lam_x: np.ndarray, lam_g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The multipliers shifted by one stage, as the controller shifts U and X for the next cycle."""
        raise NotImplementedError

    def _solution(self, sol: NlpSolution) -> tuple[np.ndarray, np.ndarray, dict]:
        """(U (Nc, 4), X (N+1, 10), info) of a solved NLP."""
        raise NotImplementedError


class IpoptSolver(WarmStartedNlp):
    """The same problem as a multiple-shooting NLP solved to convergence by IPOPT (baseline)."""

    label = "ipopt"

    def __init__(self, model: PredictionModel, cfg: ControllerConfig):
        self.model = model
        self.cfg = cfg
        N, nc = cfg.np_steps, cfg.nc_steps
        idx = block_index(cfg)
        q, s, r = weights(cfg)
        Xs = ca.MX.sym("X", N_X, N + 1)
        Us = ca.MX.sym("U", N_U, nc)
        x0 = ca.MX.sym("x0", N_X)
        xref = ca.MX.sym("xref", 3, N + 1)
        P = ca.MX.sym("P", N_P, N)
        wq = ca.MX.sym("wq", 3, N + 1)  # per-stage output weights (0 beyond the cut, Q + S at the end)
        wr = ca.MX.sym("wr", nc)  # per-block input weights (counts x R)
        widle = ca.MX.sym("widle", nc)  # idle-block weights
        ubar = ca.MX.sym("ubar", N_U, nc)
        uprev = ca.MX.sym("uprev", N_U)
        wdu0 = ca.MX.sym("wdu0")  # rate weight of the first block (0 without a previous command)
        wdu = ca.MX.sym("wdu", nc - 1)  # rate weights between active blocks
        band = ca.MX.sym("band")  # slip dead band, m/s
        Ustage = Us[:, list(idx)]
        Rmap = model.residual.map(N)
        gaps = Rmap(Xs[:, 1:], Xs[:, :N], Ustage, P)
        e = Xs[list(OUT_IDX), :] - xref
        J = (
            ca.sum2(ca.sum1(wq * e**2))
            + ca.sum2(wr.T * ca.sum1(Us**2))
            + ca.sum2(widle.T * ca.sum1((Us - ubar) ** 2))
            + wdu0 * ca.sumsqr(Us[:, 0] - uprev)
        )
        if nc > 1:
            J = J + ca.sum2(wdu.T * ca.sum1((Us[:, 1:] - Us[:, :-1]) ** 2))
        if cfg.slip_weight > 0.0:  # soft chi, as in the RTI
            w_slip = cfg.slip_weight / cfg.slip_scale_mps**2
            half_l, rw = 0.5 * model.params.wheelbase_m, model.params.wheel_radius_m
            Xk = Xs[:, 1:]
            active = ca.sign(wq[0, 1:])  # stages inside the (cut) horizon
            for i, (sx, sy) in enumerate(_WHEEL_SIGNS):
                xi, yi = sx * half_l, sy * 0.5 * P[4, :]
                cd, sd = ca.cos(P[i, :]), ca.sin(P[i, :])
                v_wx = cd * (Xk[3, :] - yi * Xk[5, :]) + sd * (Xk[4, :] + xi * Xk[5, :])
                excess = ca.fmax(ca.fabs(rw * Xk[6 + i, :] - v_wx) - band, 0.0)
                J = J + w_slip * ca.sum2(active * excess**2)
        g = ca.vertcat(ca.vec(Xs[:, 0] - x0), ca.vec(gaps))
        w = ca.vertcat(ca.vec(Xs), ca.vec(Us))
        pvec = ca.vertcat(
            x0, ca.vec(xref), ca.vec(P), ca.vec(wq), wr, widle, ca.vec(ubar), uprev, wdu0, wdu, band
        )
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.max_iter": cfg.ipopt_max_iter,
            "ipopt.tol": cfg.ipopt_tol,
            "ipopt.sb": "yes",
            "ipopt.hessian_approximation": cfg.ipopt_hessian,
        }
        if cfg.timeout_s is not None:
            opts["ipopt.max_cpu_time"] = max(cfg.timeout_s, 1e-6)
        # the NLP's functions in compiled C (nlp_codegen); a second instance for the warm start (the
        # previous cycle's primal and dual solution, shifted): small initial barrier and bound pushes
        nlp = {"x": w, "p": pvec, "f": J, "g": g}
        name = f"hil_ipopt_{N}_{nc}_{cfg.ipopt_hessian[:5]}"
        self.nlp, self.build = compiled_nlpsol(name, "ipopt", nlp, opts, model.compile)
        self.nlp_warm, _ = compiled_nlpsol(name, "ipopt", nlp, {**opts, **IPOPT_WARM_OPTS}, model.compile)
        self.q, self.s, self.r = q, s, r
        self.idx = idx
        self.nx_vars = N_X * (N + 1)
        self.lbw = np.concatenate([np.full(self.nx_vars, -np.inf), np.full(N_U * nc, cfg.u_min_nm)])
        self.ubw = np.concatenate([np.full(self.nx_vars, np.inf), np.full(N_U * nc, cfg.u_max_nm)])

    def _shift_duals(self, lam_x: np.ndarray, lam_g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        N, nc = self.cfg.np_steps, self.cfg.nc_steps
        gx = lam_g[N_X:].reshape(N, N_X)
        ux = lam_x[self.nx_vars :].reshape(nc, N_U)
        return (
            np.concatenate([lam_x[: self.nx_vars], ux[1:].reshape(-1), ux[-1]]),
            np.concatenate([lam_g[:N_X], gx[1:].reshape(-1), gx[-1]]),
        )

    def _problem(self, data: StageData, Ubar: np.ndarray, Xbar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.cfg
        N, nc, ne = cfg.np_steps, cfg.nc_steps, data.n_eff
        wq = np.zeros((3, N + 1))
        wq[:, 1 : ne + 1] = self.q[:, None]
        wq[:, ne] += self.s
        counts = np.bincount(self.idx[:ne], minlength=nc).astype(float)
        wr = counts * self.r
        widle = np.where(counts == 0, cfg.idle_block_weight / cfg.torque_scale_nm**2, 0.0)
        w_du = cfg.du_weight / cfg.du_scale_nm**2
        nblk = int(self.idx[ne - 1]) + 1
        wdu = np.where(np.arange(1, nc) < nblk, w_du, 0.0)
        uprev = np.zeros(N_U) if data.u_prev is None else np.asarray(data.u_prev, float)
        wdu0 = 0.0 if data.u_prev is None else w_du
        xref = np.zeros((3, N + 1))
        xref[:, : data.x_ref.shape[0]] = data.x_ref.T
        pvec = np.concatenate(
            [
                data.x0,
                xref.T.reshape(-1),
                data.p.reshape(-1),
                wq.T.reshape(-1),
                wr,
                widle,
                Ubar.reshape(-1),
                uprev,
                [wdu0],
                wdu,
                [data.band_mps(cfg)],
            ]
        )
        X0 = Xbar.copy()
        X0[0] = data.x0
        return pvec, np.concatenate([X0.reshape(-1), Ubar.reshape(-1)])

    def _solution(self, sol: NlpSolution) -> tuple[np.ndarray, np.ndarray, dict]:
        N, nc = self.cfg.np_steps, self.cfg.nc_steps
        X = sol.w[: self.nx_vars].reshape(N + 1, N_X)
        U = sol.w[self.nx_vars :].reshape(nc, N_U)
        return U, X, {}


@dataclass
class NlpSolution:
    """One NLP solve: ``w`` the solution (None: it raised or did not converge to a finite point), the
    duals (lam_x, lam_g) of a solution, the solver's return status, iterations, objective, and ``error``:
    "" when solved, ": <status>" when not converged, " error: <exception>" when the solver raised."""

    w: np.ndarray | None
    duals: tuple[np.ndarray, np.ndarray]
    status: str
    iterations: int
    cost: float
    error: str


def solve_nlp(cold: Any, warm: Any, lam: Any, w0: np.ndarray, p: np.ndarray, lbw, ubw) -> NlpSolution:
    """Solve an NLP baseline (IPOPT, FATROP) from ``w0``: with ``warm`` and the duals ``lam`` (lam_x0,
    lam_g0) when the previous cycle gave them, else with ``cold``; equality constraints g = 0. Never
    raises on numerical trouble."""
    nlp = cold if lam is None else warm
    kw = {} if lam is None else {"lam_x0": lam[0], "lam_g0": lam[1]}
    none = (np.zeros(0), np.zeros(0))
    try:
        sol = nlp(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0, **kw)
    except RuntimeError as e:
        return NlpSolution(None, none, "exception", 1, math.nan, f" error: {e}")  # as SolveResult's default
    st = nlp.stats()
    status, iterations = str(st.get("return_status", "?")), int(st.get("iter_count", 0))
    w = np.asarray(sol["x"]).ravel()
    if not (bool(st.get("success")) and np.all(np.isfinite(w))):
        return NlpSolution(None, none, status, iterations, math.nan, f": {status}")
    duals = (np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
    return NlpSolution(w, duals, status, iterations, float(sol["f"]), "")


def timed(fn, *args, **kwargs):
    """(result, wall seconds) of fn(*args, **kwargs)."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0
