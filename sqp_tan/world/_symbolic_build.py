"""Evaluation of a :class:`~sqp_tan.world.symbolic.SymbolicDynamics` over many particles
(internal).

Two backends evaluate the CasADi functions of a model (the step and its four
derivative tensors, each a column of ``size`` numbers per particle) on ``N``
particles at once:

- ``"compiled"``: CasADi generates C code for the functions, a small C loop over
  the particles is added, ``cc`` (``$CC``, else ``gcc``) compiles it once into a shared
  library kept in a cache folder (named by the code's SHA-256, so a model built again,
  in another process or another session, loads it without compiling), and
  :mod:`ctypes` calls it on the NumPy buffers directly;
- ``"casadi"``: ``casadi.Function.map(N)`` in CasADi's virtual machine (no compiler
  needed; about 10x slower, see docs/performance.md).

The cache folder is ``$SQP_TAN_CACHE/symbolic`` when that variable is set, else
``~/.cache/sqp_tan/symbolic``; each file is written atomically.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._io import atomic_save, atomic_write
from .._typing import FloatArray
from ..errors import ParameterError

if TYPE_CHECKING:  # the symbolic extra; imported where it is used
    import casadi

BACKENDS = ("auto", "compiled", "casadi")

_LIBS: dict[str, ctypes.CDLL] = {}
_LOCK = threading.Lock()


def compiler() -> str | None:
    """The C compiler used by the ``compiled`` backend, or ``None`` when none is found."""
    cc = os.environ.get("CC") or "gcc"
    return shutil.which(cc) or shutil.which("cc")


def cache_dir() -> Path:
    """Where compiled models are kept (see the module docstring)."""
    root = os.environ.get("SQP_TAN_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "sqp_tan"
    return base / "symbolic"


def _fallback_dir() -> Path:
    """A per-user folder under the temporary directory (the cache folder is not writable)."""
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"sqp_tan_symbolic_{uid}"


def resolve_backend(backend: str) -> str:
    """``"compiled"`` or ``"casadi"`` for ``backend`` (``"auto"``: compiled when a C
    compiler is found)."""
    if backend not in BACKENDS:
        raise ParameterError(f"backend must be one of {list(BACKENDS)}; got {backend!r}")
    if backend == "auto":
        return "compiled" if compiler() is not None else "casadi"
    if backend == "compiled" and compiler() is None:
        raise ParameterError("backend 'compiled' needs a C compiler (gcc or $CC); none was "
                             "found: use backend 'casadi'")
    return backend


def _wrapper(name: str, fun: casadi.Function, nx: int) -> str:
    """C source of ``batch_<name>(n, X, U, u_stride, out)``: ``fun`` on ``n`` particles."""
    size = int(fun.nnz_out(0))
    return f"""
int batch_{name}(long long n, const double* X, const double* U, long long us,
                 double* out) {{
  double w[{max(int(fun.sz_w()), 1)}];
  long long iw[{max(int(fun.sz_iw()), 1)}];
  const double* arg[{max(int(fun.sz_arg()), 2)}];
  double* res[{max(int(fun.sz_res()), 1)}];
  for (long long i = 0; i < n; ++i) {{
    arg[0] = X + i * {nx};
    arg[1] = U + i * us;
    res[0] = out + i * {size};
    if (sym_{name}(arg, res, iw, w, 0)) return 1;
  }}
  return 0;
}}
"""


def _source(funs: dict[str, casadi.Function], nx: int) -> str:
    import casadi as ca

    cg = ca.CodeGenerator("sqp_tan_symbolic", {"with_header": False, "casadi_real": "double",
                                               "casadi_int": "long long"})
    for fun in funs.values():
        cg.add(fun)
    return cg.dump() + "".join(_wrapper(name, fun, nx) for name, fun in funs.items())


def _compile(src: str) -> ctypes.CDLL:
    """The shared library of ``src``, from the cache or compiled once into it."""
    digest = hashlib.sha256(src.encode()).hexdigest()[:24]
    with _LOCK:
        if digest in _LIBS:
            return _LIBS[digest]
        try:
            lib_path = _build(cache_dir(), digest, src)
        except OSError:   # the cache folder is not writable: a temporary one
            lib_path = _build(_fallback_dir(), digest, src)
        lib = ctypes.CDLL(str(lib_path))
        _LIBS[digest] = lib
        return lib


def _build(d: Path, digest: str, src: str) -> Path:
    """``d/model_<digest>.so``, compiled from ``src`` unless it is there already."""
    lib_path = d / f"model_{digest}.so"
    if lib_path.is_file():
        return lib_path
    c_path = d / f"model_{digest}.c"
    atomic_write(c_path, lambda fh: fh.write(src), binary=False, suffix=".tmp")
    cc = compiler()
    assert cc is not None  # resolve_backend("compiled") found it before the model is built

    def build(tmp: str) -> None:
        proc = subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", tmp, str(c_path)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise ParameterError(f"compiling the symbolic model failed "
                                 f"({proc.stderr.strip()[:400]}); use backend 'casadi'")

    atomic_save(lib_path, build, suffix=".tmp")
    return lib_path


class Evaluator:
    """Evaluates the named CasADi functions ``funs`` (inputs ``x (nx,)``, ``u (nu,)``,
    one dense column output each) on stacks of particles."""

    def __init__(self, funs: dict[str, casadi.Function], nx: int, nu: int,
                 backend: str) -> None:
        self.funs, self.nx, self.nu = funs, nx, nu
        self.backend = resolve_backend(backend)
        self.sizes = {k: int(f.nnz_out(0)) for k, f in funs.items()}
        self._maps: dict[tuple[str, int], casadi.Function] = {}
        self._calls: dict[str, Callable[..., int]] = {}
        if self.backend == "compiled":
            lib = _compile(_source(funs, nx))
            ptr = ctypes.c_void_p
            for name in funs:
                fn = getattr(lib, f"batch_{name}")
                fn.argtypes = [ctypes.c_longlong, ptr, ptr, ctypes.c_longlong, ptr]
                fn.restype = ctypes.c_int
                self._calls[name] = fn

    def __call__(self, name: str, X: FloatArray, U: FloatArray) -> FloatArray:
        """``(N, size)``: function ``name`` at the rows of ``X (N, nx)`` and of ``U``
        (``(N, nu)``, or ``(nu,)`` shared by every particle)."""
        n = X.shape[0]
        out = np.empty((n, self.sizes[name]))
        if n == 0:
            return out
        if self.backend == "compiled":
            X = np.ascontiguousarray(X, dtype=np.float64)
            U = np.ascontiguousarray(U, dtype=np.float64)
            stride = 0 if U.ndim == 1 else self.nu
            if self._calls[name](n, X.ctypes.data, U.ctypes.data, stride, out.ctypes.data):
                raise ParameterError(f"the compiled symbolic model failed in {name}")
            return out
        key = (name, n)
        fm = self._maps.get(key)
        if fm is None:
            if len(self._maps) > 32:
                self._maps.clear()
            fm = self._maps[key] = self.funs[name].map(n)
        Ut = U[:, None] if U.ndim == 1 else U.T
        out[:] = np.asarray(fm(X.T, Ut)).T
        return out
