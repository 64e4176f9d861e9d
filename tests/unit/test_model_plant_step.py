"""The plant step compiled with the parameters as inputs (hil_gateway.model.plant_step)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hil_gateway.model.dynamics import make_plant_step, nominal_p
from hil_gateway.model.params import BurckhardtSurface, load_robot_params
from hil_gateway.model.plant_step import (
    N_THETA,
    PlantChunks,
    _Symbols,
    chunk_functions,
    model_vector,
)

P = load_robot_params()


def _perturbed(rng: np.random.Generator):
    """A parameter set several fields away from the nominal one, as a plant profile makes."""
    scale = lambda: float(rng.uniform(0.7, 1.3))  # noqa: E731
    return dataclasses.replace(
        P,
        mass_kg=P.mass_kg * scale(),
        yaw_inertia_kgm2=P.yaw_inertia_kgm2 * scale(),
        wheel_radius_m=P.wheel_radius_m * scale(),
        viscous_nms=P.viscous_nms * scale(),
        coulomb_nm=P.coulomb_nm * scale(),
        wheelbase_m=P.wheelbase_m * scale(),
    )


def _reference(params, surface, x, U, p):
    step = make_plant_step(params, surface, 1e-3, 8)
    out = []
    for u in U:
        x = np.asarray(step(x, u, p)).ravel()
        out.append(x)
    return np.array(out)


@pytest.mark.parametrize("compiled", [True, False])
def test_one_function_integrates_every_parameter_set_as_the_baked_step_does(compiled):
    rng = np.random.default_rng(7)
    chunks = PlantChunks(1e-3, 8, 5, compile=compiled)
    for surface in P.surfaces:
        params = _perturbed(rng)
        x = np.array([1.0, -2.0, 0.3, 1.2, 0.05, 0.1, 4.0, 4.3, 3.9, 4.1])
        U = rng.uniform(-6.0, 6.0, (7, 4))  # 7 steps: a chunk of 5 and one of 2
        p = nominal_p(params, rng.uniform(-0.1, 0.1, 4), grade_rad=0.05)
        got = chunks.run(x, U, p, model_vector(params, surface))
        ref = _reference(params, surface, x, U, p)
        assert got.shape == (7, 10)
        assert np.allclose(got, ref, rtol=1e-12, atol=1e-12), surface


def test_a_surface_object_and_its_name_give_the_same_parameters():
    name = next(iter(P.surfaces))
    s = P.surfaces[name]
    other = BurckhardtSurface("scaled", s.c1 * 0.8, s.c2, s.c3 * 0.5)
    assert np.array_equal(model_vector(P, name), model_vector(P, s))
    th = model_vector(P, other)
    assert th.shape == (N_THETA,)
    assert list(th[-3:]) == [other.c1, other.c2, other.c3]


def test_the_functions_are_built_once_per_step_not_per_parameter_set():
    a = PlantChunks(1e-3, 8, 5)
    b = PlantChunks(1e-3, 8, 5)
    assert a.build == b.build
    fa, _ = chunk_functions(1e-3, 8, 5, True)
    fb, _ = chunk_functions(1e-3, 8, 5, True)
    assert fa is fb  # one library for both plants; their buffers are their own
    assert a._fns[0] is not b._fns[0]


def test_an_undeclared_parameter_cannot_be_baked_into_the_code():
    sym = _Symbols(("mass_kg",))
    assert sym.mass_kg.name() == "mass_kg"
    with pytest.raises(AttributeError, match="no input 'track_nominal_m'"):
        _ = sym.track_nominal_m


def test_bad_chunk_length_is_refused():
    with pytest.raises(ValueError, match="max_chunk"):
        PlantChunks(1e-3, 8, 0)
