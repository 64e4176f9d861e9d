"""The MPC problem (eqs 12-15) solved to convergence by FATROP, in the stage-wise form it exploits.

FATROP (CasADi's ``nlpsol("fatrop")``) is an interior-point method like IPOPT whose linear algebra is a
Riccati recursion over the stages; it needs an optimal control problem whose variables and constraints
come stage by stage, with explicit dynamics ``s_{k+1} = F_k(s_k, w_k)`` between stages and constraints
that involve one stage only. The problem of ``mpc.IpoptSolver`` (implicit-Euler residuals, blocked
inputs, a rate penalty between consecutive inputs) couples neighbours, so it is rewritten, with the same
optimum, as::

    state   s_k = [x_k (10); v_k (4)]          v_k: the input of the previous stage (v_0 = u_prev)
    control w_k = [u_k (4); z_k (10)]          z_k: the implicit-Euler next state
    dynamics   s_{k+1} = [z_k; u_k]             (linear, identity: what FATROP needs)
    stage constraints  G(z_k, x_k, u_k, p_k) = 0             (the implicit-Euler step, mpc module doc)
                       u_k - v_k = 0  for k >= Nc             (move blocking: the last block is held)
                       s_0 = [x(t_j); u_prev]                 (stage 0 only)
                       u_min <= u_k <= u_max                  (eq 15, simple bounds)
    stage cost  e(z_k)' Q_{k+1} e(z_k) + r_k |u_k|^2 + w_idle,k |u_k - ubar_k|^2
                + w_du,k |u_k - v_k|^2 + w_s sum (|sigma(z_k, p_k)| - db)_+^2          (eqs 12, 14)

with the per-stage weights of IpoptSolver (R on each stage inside the cut horizon equals counts x R
per block; the idle weight on the first stage of an idle block; the rate weight on the stages of the
active blocks). The structure is given explicitly (``structure_detection = "manual"`` with nx, nu, ng
per stage). x_0 and u_prev are fixed by the stage-0 equality, so the stage 0 state has no freedom.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.mpc import (
    _WHEEL_SIGNS,
    OUT_IDX,
    NlpSolution,
    PredictionModel,
    StageData,
    WarmStartedNlp,
    block_index,
    weights,
)
from hil_gateway.control.nlp_codegen import compiled_nlpsol
from hil_gateway.model.dynamics import N_P, N_U, N_X

NS = N_X + N_U
"""FATROP state per stage: x (10) and the previous input v (4)."""

NW = N_U + N_X
"""FATROP control per stage: u (4) and the implicit-Euler next state z (10)."""

N_STAGE_P = 3 + 3 + N_P + 3 + N_U
"""Parameters per stage: x_ref at k+1 (3), output weights at k+1 (3), p_k (6), r_k, w_idle_k, w_du_k,
ubar_k (4)."""


FATROP_WARM_OPTS: dict = {"mu_init": 1e-6, "bound_push": 1e-6}
"""FATROP options of a warm-started solve (the previous cycle's primal and dual solution, shifted)."""


class FatropSolver(WarmStartedNlp):
    """The problem of ``IpoptSolver`` in stage-wise form, solved to convergence by FATROP (baseline).

    Same interface as ``IpoptSolver``: ``reset()``, ``solve(data, Ubar, Xbar, iterations)`` (never raises
    on numerical trouble). Warm start: the primal guess (Ubar, Xbar) as given by the controller.
    """

    label = "fatrop"

    def __init__(self, model: PredictionModel, cfg: ControllerConfig):
        self.model = model
        self.cfg = cfg
        N, nc = cfg.np_steps, cfg.nc_steps
        self.idx = block_index(cfg)
        self.q, self.s, self.r = weights(cfg)
        params = model.params
        w_slip = cfg.slip_weight / cfg.slip_scale_mps**2
        half_l, rw = 0.5 * params.wheelbase_m, params.wheel_radius_m
        # ---- one stage (SX) ----------------------------------------------------------------------------
        x = ca.SX.sym("x", N_X)
        v = ca.SX.sym("v", N_U)
        u = ca.SX.sym("u", N_U)
        z = ca.SX.sym("z", N_X)
        ps = ca.SX.sym("ps", N_STAGE_P)
        band = ca.SX.sym("band")
        xr, wq, pk = ps[0:3], ps[3:6], ps[6 : 6 + N_P]
        r_k, widle_k, wdu_k = ps[6 + N_P], ps[7 + N_P], ps[8 + N_P]
        ubar_k = ps[9 + N_P : 9 + N_P + N_U]
        e = z[list(OUT_IDX)] - xr
        cost = (
            ca.sum1(wq * e**2)
            + r_k * ca.sumsqr(u)
            + widle_k * ca.sumsqr(u - ubar_k)
            + wdu_k * ca.sumsqr(u - v)
        )
        if cfg.slip_weight > 0.0:  # soft chi on the state at k+1, as in IpoptSolver
            active = ca.sign(wq[0])
            for i, (sx, sy) in enumerate(_WHEEL_SIGNS):
                xi, yi = sx * half_l, sy * 0.5 * pk[4]
                cd, sd = ca.cos(pk[i]), ca.sin(pk[i])
                v_wx = cd * (z[3] - yi * z[5]) + sd * (z[4] + xi * z[5])
                excess = ca.fmax(ca.fabs(rw * z[6 + i] - v_wx) - band, 0.0)
                cost = cost + w_slip * active * excess**2
        resid = model.residual(z, x, u, pk)
        stage_cost = ca.Function("hil_fatrop_cost", [x, v, u, z, ps, band], [cost])
        stage_res = ca.Function("hil_fatrop_res", [x, v, u, z, ps], [resid])
        # ---- the whole problem, stage by stage (MX of mapped stage functions: compact generated C) ---
        nst = NS + NW
        wsym = ca.MX.sym("w", nst * N + NS)
        Wm = ca.reshape(wsym[: nst * N], nst, N)  # column k = [s_k; w_k]
        Xk, Vk = Wm[:N_X, :], Wm[N_X:NS, :]
        Uk, Zk = Wm[NS : NS + N_U, :], Wm[NS + N_U :, :]
        Snext = ca.horzcat(Wm[:NS, 1:], wsym[nst * N :])
        x0p = ca.MX.sym("x0", N_X)
        uprevp = ca.MX.sym("uprev", N_U)
        Ps = ca.MX.sym("P", N_STAGE_P, N)
        bandp = ca.MX.sym("band")
        J = ca.sum2(stage_cost.map(N)(Xk, Vk, Uk, Zk, Ps, ca.repmat(bandp, 1, N)))
        gaps = Snext - ca.vertcat(Zk, Uk)  # gap-closing (dynamics) rows, column k for stage k
        res = stage_res.map(N)(Xk, Vk, Uk, Zk, Ps)
        g = []
        rows: dict[tuple[str, int], int] = {}  # first row of each constraint group (dual shift)
        n_rows = 0
        for k in range(N):
            groups = [("gap", gaps[:, k])]
            if k == 0:
                groups.append(("init", Wm[:NS, 0] - ca.vertcat(x0p, uprevp)))
            groups.append(("res", res[:, k]))
            if k >= nc:
                groups.append(("hold", Uk[:, k] - Vk[:, k]))
            for kind, expr in groups:
                rows[kind, k] = n_rows
                n_rows += expr.numel()
                g.append(expr)
        self.nw = nst * N + NS
        pvec = ca.vertcat(x0p, uprevp, ca.vec(Ps), bandp)
        ng = [NS + N_X] + [N_X + (N_U if k >= nc else 0) for k in range(1, N)] + [0]
        opts = {
            "structure_detection": "manual",
            "N": N,
            "nx": [NS] * (N + 1),
            "nu": [NW] * N + [0],
            "ng": ng,
            "print_time": False,
            "fatrop": {"print_level": 0, "tol": cfg.ipopt_tol, "max_iter": cfg.ipopt_max_iter},
        }
        nlp = {"x": wsym, "p": pvec, "f": J, "g": ca.vertcat(*g)}
        name = f"hil_fatrop_{N}_{nc}"
        self.nlp, self.build = compiled_nlpsol(name, "fatrop", nlp, opts, model.compile)
        warm = {**opts, "fatrop": {**opts["fatrop"], **FATROP_WARM_OPTS}}
        self.nlp_warm, _ = compiled_nlpsol(name, "fatrop", nlp, warm, model.compile)
        # one-stage shift of the multipliers: new row/variable i takes the old one at shift[i]
        gshift = np.arange(n_rows)
        for (kind, k), r0 in rows.items():
            src = rows.get((kind, min(k + 1, N - 1)), r0)
            gshift[r0 : r0 + (NS if kind == "init" else N_U if kind == "hold" else N_X)] = np.arange(
                src, src + (NS if kind == "init" else N_U if kind == "hold" else N_X)
            )
        xshift = np.arange(self.nw)
        xshift[: nst * (N - 1)] += nst
        self._gshift, self._xshift = gshift, xshift
        # offsets of the stage variables in the decision vector
        self.s_off = np.array([k * (NS + NW) for k in range(N + 1)])
        lbw = np.full(self.nw, -np.inf)
        ubw = np.full(self.nw, np.inf)
        for k in range(N):
            o = self.s_off[k] + NS
            lbw[o : o + N_U] = cfg.u_min_nm
            ubw[o : o + N_U] = cfg.u_max_nm
        self.lbw, self.ubw = lbw, ubw

    def _params(self, data: StageData, Ubar: np.ndarray) -> np.ndarray:
        """The parameter vector: x0, u_prev, per-stage parameters (N_STAGE_P, N) and the slip band."""
        cfg = self.cfg
        N, nc, ne = cfg.np_steps, cfg.nc_steps, data.n_eff
        idx = self.idx
        nblk = int(idx[ne - 1]) + 1
        w_du = cfg.du_weight / cfg.du_scale_nm**2
        k = np.arange(N)
        Ps = np.zeros((N_STAGE_P, N))
        xr = np.zeros((N + 1, 3))
        xr[: data.x_ref.shape[0]] = data.x_ref
        Ps[0:3] = xr[1:].T
        wq = np.zeros((3, N))
        wq[:, :ne] = self.q[:, None]
        wq[:, ne - 1] += self.s
        Ps[3:6] = wq
        Ps[6 : 6 + N_P] = data.p.T
        Ps[6 + N_P] = np.where(k < ne, self.r, 0.0)
        Ps[7 + N_P] = np.where((k < nc) & (k >= nblk), cfg.idle_block_weight / cfg.torque_scale_nm**2, 0.0)
        wdu = np.where((k >= 1) & (k < nblk) & (k < nc), w_du, 0.0)
        wdu[0] = 0.0 if data.u_prev is None else w_du
        Ps[8 + N_P] = wdu
        Ps[9 + N_P :] = Ubar[idx].T
        uprev = np.zeros(N_U) if data.u_prev is None else np.asarray(data.u_prev, float)
        return np.concatenate([data.x0, uprev, Ps.T.reshape(-1), [data.band_mps(cfg)]])

    def _guess(self, data: StageData, Ubar: np.ndarray, Xbar: np.ndarray) -> np.ndarray:
        """The decision vector from the controller's guess (X (N+1, 10), blocked U (Nc, 4))."""
        N = self.cfg.np_steps
        X0 = Xbar.copy()
        X0[0] = data.x0
        Us = Ubar[self.idx]  # (N, 4)
        V = np.vstack([np.zeros(N_U) if data.u_prev is None else data.u_prev, Us])  # v_k = u_{k-1}
        w = np.empty(self.nw)
        for k in range(N + 1):
            o = self.s_off[k]
            w[o : o + N_X] = X0[k]
            w[o + N_X : o + NS] = V[k]
            if k < N:
                w[o + NS : o + NS + N_U] = Us[k]
                w[o + NS + N_U : o + NS + NW] = X0[k + 1]
        return w

    def _problem(self, data: StageData, Ubar: np.ndarray, Xbar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._params(data, Ubar), self._guess(data, Ubar, Xbar)

    def _shift_duals(self, lam_x: np.ndarray, lam_g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return lam_x[self._xshift], lam_g[self._gshift]

    def _solution(self, sol: NlpSolution) -> tuple[np.ndarray, np.ndarray, dict]:
        X = np.stack([sol.w[o : o + N_X] for o in self.s_off])
        U = np.stack([sol.w[o + NS : o + NS + N_U] for o in self.s_off[: self.cfg.nc_steps]])
        return U, X, {"cost": sol.cost}
