"""NLP solvers (IPOPT, FATROP) whose problem functions run as generated C code, built once and cached.

CasADi evaluates an NLP's functions (objective, constraints, their Jacobian and the Lagrangian's
Hessian) in its virtual machine unless they are compiled. ``compiled_nlpsol`` C-generates them
(``Function.generate_dependencies``), builds them with gcc into the cache of ``compiled`` (named by the
hash of the source, the flags and the CPU) and loads the solver from the library, so a baseline is not
slowed by interpreted derivatives. Without gcc or on a failed build the NLP is expanded to SX and
evaluated by the virtual machine instead (same results).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import casadi as ca

from hil_gateway.model.compiled import build_library


def compiled_nlpsol(
    name: str, plugin: str, nlp: dict, opts: dict, enabled: bool = True
) -> tuple[ca.Function, str]:
    """(solver, how): ``ca.nlpsol(name, plugin, nlp, opts)`` with its functions in compiled C.

    ``nlp`` should be MX built from function calls (maps), not expanded: its generated code then calls
    one function per stage kind and builds in seconds. ``how``: "compiled", "cached" or the reason the
    expanded (virtual machine) NLP is used.
    """
    plain = {**opts, "expand": True}
    if not enabled:
        return ca.nlpsol(name, plugin, nlp, plain), "disabled"
    base = ca.nlpsol(name, plugin, nlp, {**opts, "expand": False})
    with tempfile.TemporaryDirectory() as tmp:
        src_path = Path(tmp, f"{name}_nlp.c")
        cwd = os.getcwd()
        try:  # generate_dependencies writes into the current folder
            os.chdir(tmp)
            base.generate_dependencies(src_path.name, {"with_header": False})
        finally:
            os.chdir(cwd)
        lib, how = build_library(src_path, f"{name}_nlp", timeout_s=600.0)
    if lib is None:
        return ca.nlpsol(name, plugin, nlp, plain), how
    solver_opts = {k: v for k, v in opts.items() if k != "expand"}
    try:
        return ca.nlpsol(name, plugin, str(lib), solver_opts), how
    except RuntimeError as e:
        return ca.nlpsol(name, plugin, nlp, plain), f"load failed: {e}"
