"""Structured solve with the implicit-Euler iteration matrix M = I - h df/dx of the body model (eqs 1-8).

The state is x = [X, Y, psi, vx, vy, r, omega_1..4] (model.dynamics). Its Jacobian has a fixed
structure: the pose rows depend on psi and the body velocities only, nothing depends on X and Y, and
each wheel's speed depends on the body velocities and on itself only (eq 5: one motor torque and one
tire force per wheel). So M is block upper triangular,

    M = [[M_pp, M_pr],      p = (X, Y, psi): M_pp upper triangular (unit diagonal),
         [0,    M_rr]],     r = (vx, vy, r, omega_1..4),

and M_rr is an arrowhead matrix: a dense 3 x 3 body block, a diagonal wheel block and their couplings.
``solve`` eliminates the wheels (diagonal), solves the 3 x 3 Schur complement by its adjugate and
back-substitutes the pose rows: about a fifth of the operations of CasADi's generic symbolic solve
(a QR of the 7 x 7 block), and no square roots.

Without pivoting: the wheel pivot 1 - h d(omega_dot_i)/d(omega_i) crosses zero beyond the tire's friction
peak at low speed, where the elimination loses digits (1e-6 relative at worst in a sweep of such states,
docs/controller.md "Solvers"); an exactly zero pivot gives a non-finite result, which the RTI's checks
report as a non-finite linearisation.
"""

from __future__ import annotations

import casadi as ca

POSE = (0, 1, 2)
BODY = (3, 4, 5)
WHEELS = (6, 7, 8, 9)
N_STATE = 10


def fits(M: ca.SX) -> bool:
    """Whether the sparsity of M (10 x 10) has the structure ``solve`` relies on."""
    if M.shape != (N_STATE, N_STATE):
        return False
    nz = set(zip(*M.sparsity().get_triplet(), strict=True))
    rest = BODY + WHEELS
    below_pose = any((i, j) in nz for i in rest for j in POSE)
    pose_lower = any((i, j) in nz for i in POSE for j in POSE if i > j)
    wheel_cross = any((i, j) in nz for i in WHEELS for j in WHEELS if i != j)
    return not (below_pose or pose_lower or wheel_cross)


def solve(M: ca.SX, rhs: ca.SX) -> ca.SX:
    """M^-1 rhs for M with the structure of the module docstring (``fits``); rhs (10, m). Falls back to
    CasADi's generic symbolic solve if M does not fit."""
    if not fits(M):
        return ca.solve(M, rhs)
    b, w, p = list(BODY), list(WHEELS), list(POSE)
    inv_d = ca.vertcat(*[1.0 / M[i, i] for i in w])  # (4,) wheel pivots
    Mbw, Mwb = M[b, w], M[w, b]
    Wd = Mbw * ca.repmat(inv_d.T, len(b), 1)  # Mbw D^-1 (3, 4)
    S = M[b, b] - ca.mtimes(Wd, Mwb)  # Schur complement (3, 3)
    s_inv = _inverse3(S)
    rw = rhs[w, :]
    yb = ca.mtimes(s_inv, rhs[b, :] - ca.mtimes(Wd, rw))
    yw = ca.repmat(inv_d, 1, rhs.shape[1]) * (rw - ca.mtimes(Mwb, yb))
    y = ca.SX(N_STATE, rhs.shape[1])
    y[b, :] = yb
    y[w, :] = yw
    rest = b + w
    for i in reversed(p):  # back substitution through the upper triangular pose block
        acc = rhs[i, :] - ca.mtimes(M[i, rest], y[rest, :])
        for j in p:
            if j > i:
                acc = acc - M[i, j] * y[j, :]
        y[i, :] = acc / M[i, i]
    return y


def _inverse3(S: ca.SX) -> ca.SX:
    """The inverse of a 3 x 3 matrix by its adjugate."""
    a = [[S[i, j] for j in range(3)] for i in range(3)]
    cof = [
        [
            a[(i + 1) % 3][(j + 1) % 3] * a[(i + 2) % 3][(j + 2) % 3]
            - a[(i + 1) % 3][(j + 2) % 3] * a[(i + 2) % 3][(j + 1) % 3]
            for j in range(3)
        ]
        for i in range(3)
    ]
    inv_det = 1.0 / (a[0][0] * cof[0][0] + a[0][1] * cof[0][1] + a[0][2] * cof[0][2])
    return ca.vertcat(*[ca.horzcat(*[cof[j][i] * inv_det for j in range(3)]) for i in range(3)])
