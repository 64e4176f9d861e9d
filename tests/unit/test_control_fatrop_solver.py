"""The FATROP baseline: the stage-wise form of the IPOPT problem has IPOPT's solution; the compiled NLP
path; the bench's speed-up against the fastest converged solver."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.controller import EventMpcController
from hil_gateway.control.fatrop_solver import FatropSolver
from hil_gateway.control.mpc import IpoptSolver, PredictionModel, StageData
from hil_gateway.control.nlp_codegen import compiled_nlpsol
from hil_gateway.control.solvers import make_solver
from hil_gateway.hil.bench import add_speedups
from hil_gateway.hil.sim import run_closed_loop
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.scenario import load_scenario

PARAMS = load_robot_params()


@pytest.fixture(scope="module")
def recorded():
    """A short closed loop of Test 1 (No.2, RTI, ideal plant): the controller and its recorded states."""
    sc = load_scenario("test1", wheel_radius_m=PARAMS.wheel_radius_m)
    cfg = ControllerConfig.preset("no2")
    res = run_closed_loop(sc, PARAMS, cfg, duration_s=3.0, plant="ideal")
    a = res.log.arrays()
    ctl = EventMpcController(cfg, PARAMS, sc)
    # uncompiled NLPs (expanded, virtual machine): the same problem, no build time in a unit test
    model = PredictionModel(PARAMS, sc.surface, ctl.cfg, compile=False)
    return ctl, model, a


def _problem(ctl, a, k: int, n_eff: int | None = None) -> StageData:
    t, x = float(a["t"][k]), a["x"][k]
    _, x_ref, p = ctl.horizon(t)
    ne = ctl.horizon_steps(t) if n_eff is None else n_eff
    band = ctl.cfg.slip_band_mps(float(np.hypot(x[3], x[4])))
    return StageData(x0=x, x_ref=x_ref, p=p, n_eff=ne, u_prev=a["u"][k - 1], slip_band_mps=band)


def test_fatrop_has_the_ipopt_solution_on_recorded_states(recorded):
    ctl, model, a = recorded
    ipopt, fatrop = IpoptSolver(model, ctl.cfg), FatropSolver(model, ctl.cfg)
    # cruise, a start from rest, and cut horizons (idle blocks: n_eff < Nc, and Nc <= n_eff < Np)
    for k, n_eff in ((100, None), (5, None), (120, 3), (60, 12)):
        data = _problem(ctl, a, k, n_eff)
        Ubar, Xbar = ctl._initial_guess(data.x0, data.p, data.u_prev)
        r_i = ipopt.solve(data, Ubar, Xbar)
        r_f = fatrop.solve(data, Ubar, Xbar)
        assert r_i.ok and r_f.ok, (r_i.status, r_f.status)
        np.testing.assert_allclose(r_f.U, r_i.U, atol=1e-6)  # N m
        np.testing.assert_allclose(r_f.X, r_i.X, atol=1e-6)
        assert np.all(np.abs(r_f.U) <= ctl.cfg.u_max_nm + 1e-9)


def test_warm_started_fatrop_and_ipopt_track_the_cold_solution(recorded):
    """Shifted primal and dual warm starts (both solvers) change the iterations, not the solution."""
    ctl, model, a = recorded
    warm_f, warm_i, cold = (
        FatropSolver(model, ctl.cfg),
        IpoptSolver(model, ctl.cfg),
        IpoptSolver(model, ctl.cfg),
    )
    data = _problem(ctl, a, 80)
    Ubar, Xbar = ctl._initial_guess(data.x0, data.p, data.u_prev)
    guesses = {"f": (Ubar, Xbar), "i": (Ubar, Xbar)}
    for k in range(80, 84):
        data = _problem(ctl, a, k)
        ref = cold.solve(data, *guesses["i"])
        cold.reset()
        for key, solver in (("f", warm_f), ("i", warm_i)):
            r = solver.solve(data, *guesses[key])
            assert r.ok, r.status
            np.testing.assert_allclose(r.U, ref.U, atol=1e-6)
            guesses[key] = (np.vstack([r.U[1:], r.U[-1:]]), np.vstack([r.X[1:], r.X[-1:]]))
    assert warm_f._lam is not None and warm_i._lam is not None  # the later solves were warm


def test_fatrop_never_raises_on_bad_data(recorded):
    ctl, model, a = recorded
    solver = FatropSolver(model, ctl.cfg)
    data = _problem(ctl, a, 50)
    data.x0 = data.x0.copy()
    data.x0[3] = np.nan
    Ubar, Xbar = ctl._initial_guess(a["x"][50], data.p)
    r = solver.solve(data, Ubar, Xbar)
    assert not r.ok and "non-finite" in r.status
    np.testing.assert_array_equal(r.U, Ubar)


def test_fatrop_is_a_configurable_solver(recorded):
    ctl, model, _ = recorded
    cfg = ControllerConfig.preset("no2", solver="fatrop")
    assert isinstance(make_solver(model, cfg), FatropSolver)
    with pytest.raises(ValueError):
        ControllerConfig.preset("no2", solver="acados")


def test_compiled_nlp_gives_the_plain_solution(tmp_path, monkeypatch):
    monkeypatch.setenv("HIL_GATEWAY_CACHE", str(tmp_path))
    x = ca.MX.sym("x", 2)
    p = ca.MX.sym("p")
    nlp = {"x": x, "p": p, "f": (x[0] - p) ** 2 + 10 * (x[1] - x[0] ** 2) ** 2, "g": x[0] + x[1]}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
    plain = ca.nlpsol("plain", "ipopt", nlp, opts)
    ref = plain(x0=[0.5, 0.5], p=1.3, lbg=-np.inf, ubg=1.5)
    solver, how = compiled_nlpsol("hil_test_nlp", "ipopt", nlp, opts)
    if how != "compiled":  # no C compiler here: the plain fallback, still the same solution
        assert how in ("no C compiler",) or how.startswith(("build failed", "load failed"))
    else:
        assert list(tmp_path.glob("hil_test_nlp_nlp_*.so"))
        assert compiled_nlpsol("hil_test_nlp", "ipopt", nlp, opts)[1] == "cached"
    sol = solver(x0=[0.5, 0.5], p=1.3, lbg=-np.inf, ubg=1.5)
    np.testing.assert_allclose(np.asarray(sol["x"]), np.asarray(ref["x"]), atol=1e-9)


def test_speedup_is_against_the_fastest_converged_solver():
    def entry(controller, solver, median, fallbacks=0):
        return {"controller": controller, "solver": solver, "solve_ms_median": median, "fallbacks": fallbacks}

    entries = [
        entry("no1", "rti", 1.0),
        entry("no1", "ipopt", 30.0),
        entry("no1", "fatrop", 20.0),
        entry("no1", "ipopt-lbfgs", 10.0, fallbacks=3),  # not converged every cycle: no baseline
        entry("no2", "rti", 0.5),
        entry("no2", "ipopt", 8.0),
    ]
    add_speedups(entries)
    rti1, ipopt1, fatrop1 = entries[0], entries[1], entries[2]
    assert rti1["fastest_converged_solver"] == "fatrop"
    assert rti1["speedup_vs_fastest_converged"] == pytest.approx(20.0)
    assert rti1["speedup_vs_ipopt"] == pytest.approx(30.0)
    assert fatrop1["speedup_vs_fastest_converged"] == pytest.approx(1.0)
    assert ipopt1["speedup_vs_fastest_converged"] == pytest.approx(20.0 / 30.0)
    assert entries[4]["fastest_converged_solver"] == "ipopt"
    assert entries[4]["speedup_vs_fastest_converged"] == pytest.approx(16.0)
