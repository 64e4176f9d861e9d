"""C code generation of small CasADi functions (built once with the system gcc, cached) and a low-overhead
caller that evaluates into preallocated numpy arrays (CasADi's FunctionBuffer).

Cache folder: ``$HIL_GATEWAY_CACHE`` or ``~/.cache/hil-gateway``; a library is named by the hash of its
generated C source, so a changed model or parameter file builds a new one. Without gcc, or if the build
fails, the uncompiled (virtual machine) function is used: same results, slower.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np


def cache_dir() -> Path:
    """Folder of the compiled libraries."""
    env = os.environ.get("HIL_GATEWAY_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "hil-gateway"


CFLAGS = ("-O3", "-march=native")
"""gcc flags: the generated code is straight-line floating point; -O3 -march=native halves the time of
the RTI's condensing against -O2 (measured, docs/controller.md). ``$HIL_GATEWAY_CFLAGS`` overrides them
(space-separated)."""


def cpu_id() -> str:
    """The CPU model (part of a library's name: -march=native code must not load on another CPU)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("model name", "flags")):
                return line
    except OSError:
        pass
    return platform.machine()


def build_library(c_file: Path, stem: str, timeout_s: float = 300.0) -> tuple[Path | None, str]:
    """(library, how): the shared library of the C source ``c_file`` in ``cache_dir()``, built with gcc
    unless it is there already. ``how`` is "compiled", "cached" or why there is no library (None). The
    library's name hashes the C source, the gcc flags and the CPU model."""
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        return None, "no C compiler"
    env_flags = os.environ.get("HIL_GATEWAY_CFLAGS")
    flags = tuple(env_flags.split()) if env_flags else CFLAGS
    key = c_file.read_bytes() + " ".join(flags).encode() + cpu_id().encode()
    folder = cache_dir()
    lib = folder / f"{stem}_{hashlib.sha256(key).hexdigest()[:16]}.so"
    if lib.exists():
        return lib, "cached"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        part = folder / f".{lib.name}.{os.getpid()}.part"
        subprocess.run(
            [gcc, *flags, "-fPIC", "-shared", str(c_file), "-o", str(part)],
            check=True,
            capture_output=True,
            timeout=timeout_s,
        )
        os.replace(part, lib)  # atomic: concurrent builders never load a half-written file
    except (OSError, subprocess.SubprocessError) as e:
        return None, f"build failed: {e}"
    return lib, "compiled"


def compile_function(fn: ca.Function, enabled: bool = True) -> tuple[ca.Function, str]:
    """(function, how): the C-compiled version of ``fn`` if possible, else ``fn`` itself.

    ``how`` is "compiled", "cached" or the reason the plain function is used (``build_library``).
    """
    (out,), how = compile_functions((fn,), fn.name(), enabled)
    return out, how


def compile_functions(
    fns: tuple[ca.Function, ...], stem: str, enabled: bool = True
) -> tuple[tuple[ca.Function, ...], str]:
    """(functions, how): ``fns`` C-generated into one library (one gcc build, named ``stem`` and the
    source's hash) and loaded from it, or ``fns`` themselves; ``how`` as for ``compile_function``."""
    if not enabled:
        return fns, "disabled"
    with tempfile.TemporaryDirectory() as tmp:
        cname = f"{stem}.c"
        cg = ca.CodeGenerator(cname, {"with_header": False})
        for fn in fns:
            cg.add(fn)
        cg.generate(tmp + os.sep)
        lib, how = build_library(Path(tmp, cname), stem)
    if lib is None:
        return fns, how
    try:
        return tuple(ca.external(fn.name(), str(lib)) for fn in fns), how
    except RuntimeError as e:
        return fns, f"load failed: {e}"


class BufferedFunction:
    """Evaluate a dense-input/dense-output CasADi function into preallocated arrays (no DM conversion).

    ``call(*inputs)`` copies each input into its buffer, evaluates and returns the output arrays (views
    of the internal buffers: copy them if kept across calls).
    """

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self._in = [np.zeros(fn.size_in(i), order="F") for i in range(fn.n_in())]
        self._out = [np.zeros(fn.size_out(i), order="F") for i in range(fn.n_out())]
        for i in range(fn.n_in()):
            if fn.nnz_in(i) != self._in[i].size:
                raise ValueError(f"{fn.name()}: input {i} is sparse; BufferedFunction needs dense inputs")
        for i in range(fn.n_out()):
            if fn.nnz_out(i) != self._out[i].size:
                raise ValueError(f"{fn.name()}: output {i} is sparse; BufferedFunction needs dense outputs")
        self._buf, self._eval = fn.buffer()
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a.reshape(-1, order="F")))
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a.reshape(-1, order="F")))

    @property
    def inputs(self) -> list[np.ndarray]:
        """The input buffers (Fortran-ordered, the functions' shapes): write into them, then ``evaluate``."""
        return self._in

    @property
    def outputs(self) -> list[np.ndarray]:
        """The output buffers ``evaluate`` writes."""
        return self._out

    def evaluate(self) -> None:
        """Evaluate on the input buffers as they are."""
        self._eval()

    def call(self, *inputs: np.ndarray) -> list[np.ndarray]:
        for buf, x in zip(self._in, inputs, strict=True):
            # the array method: np.reshape's dispatch costs about as much as the copy of a small input
            np.copyto(buf, x.reshape(buf.shape) if type(x) is np.ndarray else np.reshape(x, buf.shape))
        self._eval()
        return self._out
