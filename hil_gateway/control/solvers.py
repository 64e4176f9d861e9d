"""The solver a controller configuration selects (``ControllerConfig.solver``).

A module of its own because ``fatrop_solver`` builds on the problem definitions of ``mpc``.
"""

from __future__ import annotations

from hil_gateway.control.config import ControllerConfig
from hil_gateway.control.fatrop_solver import FatropSolver
from hil_gateway.control.mpc import IpoptSolver, PredictionModel, RtiSolver


def make_solver(model: PredictionModel, cfg: ControllerConfig) -> RtiSolver | IpoptSolver | FatropSolver:
    """The solver the configuration selects: "rti", "ipopt" or "fatrop"."""
    solvers = {"rti": RtiSolver, "ipopt": IpoptSolver, "fatrop": FatropSolver}
    if cfg.solver not in solvers:
        raise ValueError(f"unknown solver {cfg.solver!r}; known: {sorted(solvers)}")
    return solvers[cfg.solver](model, cfg)
