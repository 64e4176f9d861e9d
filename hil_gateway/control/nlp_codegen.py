"""NLP solvers (IPOPT, FATROP) whose problem functions run as generated C code, built once and cached.

CasADi evaluates an NLP's functions (objective, constraints, their Jacobian and the Lagrangian's
Hessian) in its virtual machine unless they are compiled. ``compiled_nlpsol`` C-generates them
(``Function.generate_dependencies``), builds them with gcc into the cache of ``compiled`` (named by the
hash of the source, the flags and the CPU) and loads the solver from the library, so a baseline is not
slowed by interpreted derivatives. Without gcc or on a failed build the NLP is expanded to SX and
evaluated by the virtual machine instead (same results).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

from hil_gateway.model.compiled import CFLAGS, cache_dir, cpu_id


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
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        return ca.nlpsol(name, plugin, nlp, plain), "no C compiler"
    base = ca.nlpsol(name, plugin, nlp, {**opts, "expand": False})
    env_flags = os.environ.get("HIL_GATEWAY_CFLAGS")
    flags = tuple(env_flags.split()) if env_flags else CFLAGS
    with tempfile.TemporaryDirectory() as tmp:
        src_path = Path(tmp, f"{name}_nlp.c")
        cwd = os.getcwd()
        try:  # generate_dependencies writes into the current folder
            os.chdir(tmp)
            base.generate_dependencies(src_path.name, {"with_header": False})
        finally:
            os.chdir(cwd)
        src = src_path.read_bytes()
        digest = hashlib.sha256(src + " ".join(flags).encode() + cpu_id().encode()).hexdigest()[:16]
        folder = cache_dir()
        lib = folder / f"{name}_nlp_{digest}.so"
        how = "cached"
        if not lib.exists():
            try:
                folder.mkdir(parents=True, exist_ok=True)
                part = folder / f".{lib.name}.{os.getpid()}.part"
                subprocess.run(
                    [gcc, *flags, "-fPIC", "-shared", str(src_path), "-o", str(part)],
                    check=True,
                    capture_output=True,
                    timeout=600,
                )
                os.replace(part, lib)  # atomic: concurrent builders never load a half-written file
                how = "compiled"
            except (OSError, subprocess.SubprocessError) as e:
                return ca.nlpsol(name, plugin, nlp, plain), f"build failed: {e}"
    solver_opts = {k: v for k, v in opts.items() if k != "expand"}
    try:
        return ca.nlpsol(name, plugin, str(lib), solver_opts), how
    except RuntimeError as e:
        return ca.nlpsol(name, plugin, nlp, plain), f"load failed: {e}"
