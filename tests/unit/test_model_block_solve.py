"""The structured solve with the implicit-Euler iteration matrix equals CasADi's generic one."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from hil_gateway.model import block_solve
from hil_gateway.model.dynamics import N_P, N_U, N_X, continuous_dynamics
from hil_gateway.model.params import load_robot_params

PARAMS = load_robot_params()


def _systems(surface: str, h_s: float):
    x = ca.SX.sym("x", N_X)
    u = ca.SX.sym("u", N_U)
    p = ca.SX.sym("p", N_P)
    f = continuous_dynamics(x, u, p, PARAMS, surface, smooth=True)
    M = ca.SX.eye(N_X) - h_s * ca.jacobian(f, x)
    rhs = ca.horzcat(f, ca.SX.eye(N_X), h_s * ca.jacobian(f, u))
    generic = ca.Function("generic", [x, u, p], [ca.solve(M, rhs)])
    structured = ca.Function("structured", [x, u, p], [block_solve.solve(M, rhs)])
    return M, generic, structured


@pytest.mark.parametrize("surface", sorted(PARAMS.surfaces))
def test_the_structured_solve_equals_the_generic_one_on_every_surface(surface):
    M, generic, structured = _systems(surface, 0.02)
    assert block_solve.fits(M)
    assert structured.n_instructions() < 0.6 * generic.n_instructions()
    rng = np.random.default_rng(1)
    r = PARAMS.wheel_radius_m
    for _ in range(50):
        v = rng.uniform(0.0, 3.0)
        x = np.array([5.0, -2.0, 0.4, v, 0.05, 0.1, *(v / r * (1.0 + rng.normal(0.0, 0.2, 4)))])
        x[3:6] += rng.normal(0.0, 0.05, 3)
        u = rng.normal(0.0, 10.0, N_U)
        p = np.concatenate([rng.normal(0.0, 0.2, 4), [rng.uniform(0.0, 2.0), rng.normal(0.0, 0.5)]])
        a, b = np.asarray(generic(x, u, p)), np.asarray(structured(x, u, p))
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9 * np.max(np.abs(a)))


def test_a_matrix_without_the_structure_falls_back_to_the_generic_solve():
    A = ca.SX.sym("A", N_X, N_X)  # dense: the pose rows are not upper triangular
    b = ca.SX.sym("b", N_X)
    assert not block_solve.fits(A)
    f = ca.Function("f", [A, b], [block_solve.solve(A, b)])
    rng = np.random.default_rng(2)
    Am = rng.normal(size=(N_X, N_X)) + 5.0 * np.eye(N_X)
    bv = rng.normal(size=N_X)
    np.testing.assert_allclose(np.asarray(f(Am, bv)).ravel(), np.linalg.solve(Am, bv), rtol=1e-10)


@pytest.mark.parametrize("surface", ["dry_asphalt", "wet_asphalt"])
def test_beyond_the_friction_peak_at_low_speed_the_structured_solve_stays_close(surface):
    """Where the wheel pivot 1 - h d(omega_dot)/d(omega) crosses zero (large slip at low speed) the
    elimination without pivoting loses digits but stays within 1e-5 of the generic solve."""
    _, generic, structured = _systems(surface, 0.02)
    pivots = _wheel_pivots(surface, 0.02)
    r = PARAMS.wheel_radius_m
    p = np.array([0.05, 0.05, 0.05, 0.05, PARAMS.track_nominal_m, 0.0])
    u = np.zeros(N_U)
    smallest = np.inf
    for v in np.linspace(0.0, 0.7, 15):
        for ratio in np.linspace(-1.0, 1.0, 41):
            x = np.array([0, 0, 0, v, 0.01, 0.02, *(v * ratio / r * np.array([1, 1.01, 0.99, 1.02]))])
            a, b = np.asarray(generic(x, u, p)), np.asarray(structured(x, u, p))
            assert np.all(np.isfinite(b))
            assert np.max(np.abs(a - b)) <= 1e-5 * np.max(np.abs(a))
            smallest = min(smallest, float(np.min(np.abs(np.asarray(pivots(x, u, p))))))
    assert smallest < 0.05  # the sweep does reach pivots near zero


def _wheel_pivots(surface: str, h_s: float) -> ca.Function:
    x = ca.SX.sym("x", N_X)
    u = ca.SX.sym("u", N_U)
    p = ca.SX.sym("p", N_P)
    A = ca.jacobian(continuous_dynamics(x, u, p, PARAMS, surface, smooth=True), x)
    return ca.Function("pivots", [x, u, p], [ca.vertcat(*[1.0 - h_s * A[i, i] for i in range(6, N_X)])])
