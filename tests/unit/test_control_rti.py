"""The robust RTI: exact implicit-Euler sensitivities, the compiled condensing against a numpy
reference, the safeguard against a diverging step, a tight arc in closed loop, offset-free tracking."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import plant_emulator.physics as physics
from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.controller import EventMpcController
from hil_gateway.control.mpc import (
    N_ROWS,
    PredictionModel,
    RtiFunctions,
    RtiSolver,
    StageData,
    block_index,
    slip_velocity_rows,
)
from hil_gateway.hil.sim import run_closed_loop
from hil_gateway.model.dynamics import N_U, N_X, nominal_p, rolling_state
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.scenario import scenario_from_dict

PARAMS = load_robot_params()


def _straight(duration: float, speed: float = 1.0, controller: str = "no2"):
    doc = {
        "name": "straight",
        "controller": controller,
        "duration_s": duration,
        "speed": {"cruise_mps": speed, "initial_mps": speed, "stop_at_end": False},
        "path": [{"type": "straight", "length_m": 80.0}],
    }
    return scenario_from_dict(doc, "test")


def test_exact_sensitivities_match_finite_differences_of_the_step():
    model = PredictionModel(PARAMS, "dry_asphalt", ControllerConfig.preset("no2"))
    # off the quasi-steady state: wheel 1 spinning 2 cm/s faster, lateral and yaw motion, turning wheels
    x = rolling_state(0.8, PARAMS)
    x[4], x[5], x[6] = 0.02, 0.1, x[6] + 0.2
    u = np.array([0.3, -0.2, 0.5, 0.1])
    p = nominal_p(PARAMS, (0.2, -0.2, 0.12, -0.12))
    F, dFdx, dFdu = model.sensitivities(x, u, p)
    np.testing.assert_allclose(np.asarray(model.residual(F, x, u, p)).ravel(), 0.0, atol=1e-10)
    eps = 1e-6
    fd_x = np.column_stack(
        [(model.step(x + e, u, p, F) - model.step(x - e, u, p, F)) / (2 * eps) for e in np.eye(N_X) * eps]
    )
    fd_u = np.column_stack(
        [(model.step(x, u + e, p, F) - model.step(x, u - e, p, F)) / (2 * eps) for e in np.eye(N_U) * eps]
    )
    np.testing.assert_allclose(dFdx, fd_x, atol=1e-7 * max(1.0, np.max(np.abs(fd_x))))
    np.testing.assert_allclose(dFdu, fd_u, atol=1e-7 * max(1.0, np.max(np.abs(fd_u))))
    # the terms the old linearly-implicit Euler sensitivities dropped are not small here
    assert np.max(np.abs(dFdx - np.linalg.inv(np.eye(N_X) - model.h * _jac_f(model, x, u, p)))) > 1e-2


def _jac_f(model: PredictionModel, x, u, p) -> np.ndarray:
    eps = 1e-7
    f = lambda xx: np.asarray(model.f(xx, u, p)).ravel()  # noqa: E731
    return np.column_stack([(f(x + e) - f(x - e)) / (2 * eps) for e in np.eye(N_X) * eps])


def _reference_condensing(model: PredictionModel, cfg: ControllerConfig, X, U, P, Xr, Wq, Ws, db):
    """Per-stage numpy condensing from the definitions (docs/controller.md): J, r, xz, G, g, nu."""
    N, Nc = cfg.np_steps, cfg.nc_steps
    nb, idx = Nc * N_U, block_index(cfg)
    stage = [np.asarray(model.stage(X[k], X[k + 1], U[idx[k]], P[k])) for k in range(N)]
    Ad = [s[:, 1 : 1 + N_X] for s in stage]
    Bd = [s[:, 1 + N_X :] for s in stage]
    G = np.zeros((N + 1, N_X, nb))
    g = np.zeros((N + 1, N_X))
    for k in range(N):
        g[k + 1] = Ad[k] @ g[k] + stage[k][:, 0] - X[k + 1]
        G[k + 1] = Ad[k] @ G[k]
        G[k + 1][:, idx[k] * N_U : (idx[k] + 1) * N_U] += Bd[k]
    Xz = X + g
    C = slip_velocity_rows(P, model.params)
    J, r, q = [], [], []
    for k in range(1, N + 1):
        s = C[k - 1] @ Xz[k]
        w = Ws[0, k - 1] * (np.abs(s) > db)
        rs = w * (s - np.sign(s) * db)
        J.append(np.vstack([Wq[:, k - 1, None] * G[k][:3], w[:, None] * (C[k - 1] @ G[k])]))
        r.append(np.concatenate([Wq[:, k - 1] * (Xz[k][:3] - Xr[k - 1]), rs]))
        q.append(
            np.concatenate([Wq[:, k - 1] ** 2 * (Xz[k][:3] - Xr[k - 1]), np.zeros(7)]) + C[k - 1].T @ (w * rs)
        )
    lam = q[N - 1]
    nu = np.zeros((N, N_X))
    for i in range(N - 1, -1, -1):
        nu[i] = Ad[i].T @ lam
        lam = nu[i] + (q[i - 1] if i > 0 else 0.0)
    return np.vstack(J), np.concatenate(r), Xz, G, g, nu


def test_compiled_condensing_equals_a_numpy_reference_on_a_random_problem():
    cfg = ControllerConfig.preset("no2")
    model = PredictionModel(PARAMS, "dry_asphalt", cfg)
    fns = RtiFunctions(model, cfg)
    N, Nc, idx = cfg.np_steps, cfg.nc_steps, block_index(cfg)
    rng = np.random.default_rng(0)
    x0 = rolling_state(1.0, PARAMS)
    X = np.array([x0 + 0.02 * k * np.eye(N_X)[0] for k in range(N + 1)]) + rng.normal(0, 0.01, (N + 1, N_X))
    U = rng.normal(0.1, 0.2, (Nc, N_U))
    P = np.zeros((N, 6))
    P[:, :4] = rng.normal(0, 0.1, (N, 4))
    P[:, 4] = 1.4
    Xr = X[1:, :3] + rng.normal(0, 0.01, (N, 3))
    Wq = rng.uniform(1, 100, (3, N))
    Ws = rng.uniform(1, 100, (1, N))
    db = 0.005
    # tail 0; the first-stage Newton replaces X[1] only if it lowers the residual: use the node it uses
    Ro, Xu, Mu, _, *chunks = (a.copy() for a in fns.lin.call(X.T, U[idx].T, P.T, Xr.T, Wq, Ws, db, 0.0, N))
    Xused = Xu.T
    np.testing.assert_array_equal(Xused[2:], X[2:])
    J, r, Xz, G, g, nu = _reference_condensing(model, cfg, Xused, U, P, Xr, Wq, Ws, db)
    assert np.count_nonzero(r.reshape(N, N_ROWS)[:, 3:]) > 0  # slip rows active somewhere
    np.testing.assert_allclose(Ro[:N_ROWS].T.reshape(-1), r, atol=1e-9 * np.max(np.abs(r)))
    np.testing.assert_allclose(Ro[N_ROWS : N_ROWS + N_X].T, Xz[1:], atol=1e-9)
    Gd, gd = fns.dense_sensitivities(chunks)
    np.testing.assert_allclose(Gd.transpose(0, 2, 1), G[1:], atol=1e-9 * np.max(np.abs(G)))
    np.testing.assert_allclose(gd, g[1:], atol=1e-9)
    mu_ref = cfg.merit_multiplier_factor * 2.0 * np.abs(nu.T) + (cfg.merit_gap_weight / model.scales)[:, None]
    np.testing.assert_allclose(Mu, mu_ref, rtol=1e-8, atol=1e-9)
    # and the QP the solver assembles (its own weights, u_prev given) equals the reference condensed QP
    solver = RtiSolver(model, cfg)
    Xs = X.copy()
    Xs[:, 6:] += rng.normal(0, 2.0, (N + 1, 4))  # wheel slip beyond the 0.06 m/s dead band here and there
    x_ref = np.vstack([X[:1, :3], Xr])
    u_prev = rng.normal(0.1, 0.1, N_U)
    data = StageData(x0=Xs[0], x_ref=x_ref, p=P, n_eff=N, u_prev=u_prev)
    H, grad, Xlin = solver.condensed_qp(data, U, Xs)
    Wq2, Ws2 = solver._weights(N)
    J, r, *_ = _reference_condensing(model, cfg, Xlin, U, P, Xr, Wq2, Ws2, cfg.slip_deadband_mps)
    assert np.count_nonzero(r.reshape(N, N_ROWS)[:, 3:]) > 0
    wdu = cfg.du_weight / cfg.du_scale_nm**2
    Hu = np.diag(np.repeat(np.bincount(idx, minlength=Nc) * solver.r, N_U))
    Dm = np.eye(Nc) - np.eye(Nc, k=-1)
    Hu += wdu * np.kron(Dm.T @ Dm, np.eye(N_U))
    gu = Hu @ U.reshape(-1)
    gu[:N_U] -= wdu * u_prev
    np.testing.assert_allclose(H, J.T @ J + Hu, rtol=1e-9, atol=1e-9 * np.max(np.abs(H)))
    np.testing.assert_allclose(grad, J.T @ r + gu, rtol=1e-9, atol=1e-9 * np.max(np.abs(grad)))
    # a cut horizon inside a chunk: only the first ne stages and the blocks acting in them count
    ne = 13
    nbe = int(idx[ne - 1] + 1) * N_U
    data = StageData(x0=Xs[0], x_ref=x_ref, p=P, n_eff=ne, u_prev=u_prev)
    H, grad, Xlin = solver.condensed_qp(data, U, Xs)
    Wq3, Ws3 = solver._weights(ne)
    J, r, *_ = _reference_condensing(model, cfg, Xlin, U, P, Xr, Wq3, Ws3, cfg.slip_deadband_mps)
    assert np.count_nonzero(r.reshape(N, N_ROWS)[:ne, 3:]) > 0
    assert not np.any(J[:, nbe:])  # no output of the first ne stages depends on the later blocks
    Hc = solver._input_hessian(nbe, ne, True)
    gc = Hc @ U.reshape(-1)[:nbe]
    gc[:N_U] -= wdu * u_prev
    Jc = J[:, :nbe]
    np.testing.assert_allclose(H, Jc.T @ Jc + Hc, rtol=1e-9, atol=1e-9 * np.max(np.abs(H)))
    np.testing.assert_allclose(grad, Jc.T @ r + gc, rtol=1e-9, atol=1e-9 * np.max(np.abs(grad)))


def test_safeguard_rejects_a_diverging_step_and_counts_it():
    sc = _straight(10.0)
    ctl = EventMpcController(ControllerConfig.preset("no2"), PARAMS, sc)
    x = sc.initial_state.copy()
    for k in range(5):
        assert ctl.step(0.02 * k, x).solver_ok
        x = ctl._X[0].copy()
    t = 0.1
    _, x_ref, p = ctl.horizon(t)
    data = StageData(x0=x, x_ref=x_ref, p=p, n_eff=ctl.cfg.np_steps, u_prev=ctl._last_u)
    # a corrupted warm start: the plan's wheels spin at 300 rad/s (30 m/s rim speed) from stage 5 on
    Xbad = ctl._X.copy()
    Xbad[5:, 6:] = 300.0
    res = ctl.solver.solve(data, ctl._U, Xbad)
    assert not res.ok and res.status.startswith("diverging plan")
    assert sum(res.info["safeguard"].values()) >= 1
    # the controller re-initialises from the safe guess, counts it and commands a finite, bounded torque
    ctl._X = Xbad
    cmd = ctl.step(t, x)
    sg = ctl.stats.safeguard
    assert sg.get("reinit", 0) == 1 and any(k.startswith(("diverged", "step_rejected")) for k in sg)
    assert cmd.solver_ok and "re-initialised" in cmd.info["status"]
    assert np.all(np.isfinite(cmd.motor_torque_nm)) and np.max(np.abs(cmd.motor_torque_nm)) < 1.0
    assert ctl.step(t + 0.02, x).solver_ok  # and goes on normally


def test_short_tight_arc_keeps_slip_and_error_bounded():
    # the curvature step of a 3 m arc at 0.8 m/s enters the horizon at t = 1.3 s; before, the RTI
    # diverged there (200 % slip, the robot stalled)
    doc = {
        "name": "arc",
        "controller": "no2",
        "duration_s": 5.0,
        "speed": {"cruise_mps": 0.8, "initial_mps": 0.8, "stop_at_end": False},
        "path": [
            {"type": "straight", "length_m": 1.5},
            {"type": "arc", "radius_m": 3.0, "angle_deg": 90.0},
            {"type": "straight", "length_m": 5.0},
        ],
    }
    sc = scenario_from_dict(doc, "test")
    res = run_closed_loop(sc, PARAMS, ControllerConfig.preset("no2"), plant="ideal")
    a = res.log.arrays()
    assert res.metrics["fallbacks"] == 0 and not res.metrics["diverged"]
    assert res.metrics["max_abs_slip"] < 0.03
    assert np.max(np.abs(a["error"][:, :2])) < 0.03
    assert np.max(np.abs(np.rad2deg(a["error"][:, 2]))) < 1.5
    s_end, _ = sc.path.project(a["x"][-1, 0], a["x"][-1, 1])
    assert s_end == pytest.approx(0.8 * a["t"][-1], abs=0.05)  # kept to the time law through the curve


@pytest.fixture
def steering_bias(monkeypatch):
    """The plant's wheels are yawed 0.5 deg left of what the legs are commanded (all four)."""
    orig = physics.PlantPhysics._update_p

    def biased(self):
        orig(self)
        self._p[:4] += np.deg2rad(0.5)

    monkeypatch.setattr(physics.PlantPhysics, "_update_p", biased)


def _lateral(a: dict) -> np.ndarray:
    e = a["x"][:, :2] - a["x_ref"][:, :2]
    psi = a["x_ref"][:, 2]
    return -np.sin(psi) * e[:, 0] + np.cos(psi) * e[:, 1]


def test_offset_free_tracking_of_a_steering_bias(steering_bias):
    sc = _straight(24.0)
    res = run_closed_loop(sc, PARAMS, ControllerConfig.preset("no2"), plant="ideal")
    lat = _lateral(res.log.arrays())
    assert np.max(np.abs(lat)) < 0.05
    assert np.mean(np.abs(lat[-100:])) < 0.003  # the last 2 s: the steady lateral error is gone
    # without the integral action the same bias leaves a growing/steady offset of centimetres
    cfg0 = ControllerConfig.preset(
        "no2", integral_gain_heading_radpms=0.0, heading_gain_radpm=0.0, integral_grade_radpms=0.0
    )
    res0 = run_closed_loop(dataclasses.replace(sc, duration_s=8.0), PARAMS, cfg0, plant="ideal")
    assert np.mean(np.abs(_lateral(res0.log.arrays())[-100:])) > 0.02


def test_warm_up_solves_once_and_leaves_the_controller_as_it_was():
    """``EventMpcController.warm_up`` pays the first calls before the control loop: the steps after it are
    the steps a fresh controller takes (same commands, same statistics), and a bad state does nothing."""
    sc = _straight(2.0, controller="no1")
    cfg = ControllerConfig.preset("no1", dt_s=0.02)
    cold, warm = EventMpcController(cfg, PARAMS, sc), EventMpcController(cfg, PARAMS, sc)
    assert warm.warm_up(np.full(N_X, np.nan)) == 0.0
    assert warm.warm_up(sc.initial_state) > 0.0
    assert warm.stats == cold.stats  # not a control cycle
    x = sc.initial_state.copy()
    for k in range(5):
        a, b = cold.step(0.02 * k, x), warm.step(0.02 * k, x)
        np.testing.assert_array_equal(a.motor_torque_nm, b.motor_torque_nm)
        assert a.solver_ok and b.solver_ok and a.info["iterations"] == b.info["iterations"]
        x = x + 0.02 * np.r_[x[3], 0.0, 0.0, np.zeros(7)]  # roll on at the measured speed
    assert warm.stats == cold.stats
