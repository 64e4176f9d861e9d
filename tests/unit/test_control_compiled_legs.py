"""Compiled stage functions give the same numbers as CasADi's VM; command -> cylinder targets (IK)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from hil_gateway.control.legs import LegTargets
from hil_gateway.control.types import ControlCommand
from hil_gateway.model.compiled import BufferedFunction, compile_function
from hil_gateway.model.params import load_robot_params
from hil_gateway.model.stewart import leg_fk


def test_compiled_and_buffered_function_match_the_plain_one(tmp_path, monkeypatch):
    monkeypatch.setenv("HIL_GATEWAY_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 3, 2)
    y = ca.SX.sym("y", 2)
    f = ca.Function("hil_test_fn", [x, y], [ca.densify(ca.vertcat(ca.sin(x) @ y, ca.vec(x) * 2).T)])
    fc, how = compile_function(f)
    assert how in ("compiled", "cached") or how.startswith(("no C compiler", "build failed"))
    X = np.arange(6.0).reshape(3, 2)
    Y = np.array([0.5, -1.0])
    ref = np.asarray(f(X, Y))
    np.testing.assert_allclose(np.asarray(fc(X, Y)), ref, rtol=1e-14)
    (out,) = BufferedFunction(fc).call(X, Y)
    np.testing.assert_allclose(out, ref, rtol=1e-14)
    if how == "compiled":  # second time: loaded from the cache, no rebuild
        assert compile_function(f)[1] == "cached"
        assert len(list(tmp_path.glob("hil_test_fn_*.so"))) == 1


def test_buffered_function_rejects_sparse_outputs():
    x = ca.SX.sym("x", 2)
    f = ca.Function("sp", [x], [ca.jacobian(x[0] * 2, x)])  # structurally sparse
    with pytest.raises(ValueError, match="sparse"):
        BufferedFunction(f)


def test_leg_targets_realise_track_raise_and_steering():
    params = load_robot_params()
    legs = LegTargets(params)
    cmd = ControlCommand(
        motor_torque_nm=np.zeros(4),
        steering_rad=np.array([0.1, -0.1, 0.08, -0.08]),
        track_m=1.7,
        body_raise_m=0.3,
        gamma=1,
        behaviour="widen",
        solve_s=0.0,
        solver_ok=True,
        tracking_error=np.zeros(3),
    )
    elong = legs.elongations(cmd)
    assert elong.shape == (4, 6)
    for i, geom in enumerate(legs.geoms):
        pose = leg_fk(elong[i], geom)
        assert pose.lateral_m == pytest.approx(0.15, abs=1e-9)  # (1.7 - 1.4) / 2 outwards
        assert pose.height_m == pytest.approx(0.3, abs=1e-9)
        assert pose.yaw_rad == pytest.approx(cmd.steering_rad[i], abs=1e-9)
