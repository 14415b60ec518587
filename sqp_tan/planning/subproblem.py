"""The convex SCP subproblem, compiled once and re-solved (internal layer of
:mod:`sqp_tan.scp`).

:class:`ConvexSubproblem` is the CVXPY problem, built **once** per shape with
``cvxpy.Parameter`` s (DPP) and re-solved with new values; the raw-OSQP fast
path (the private module ``sqp_tan._qp_osqp``) solves the same QPs without CVXPY. Both are cached
per thread (:func:`get_subproblem`) and their warm-start state is dropped by
:func:`reset_solver_state`. The data ``P, q, c`` (and, for ``inv-pos``, ``a, G``)
come from a :class:`~sqp_tan.fisher_models.ConvexModel`.

>>> sub = get_subproblem(4, 6, 0, "clarabel")
>>> sub.problem.is_dcp(dpp=True)
True
"""

from __future__ import annotations

import threading
import time
from typing import Any

import cvxpy as cp
import numpy as np

from ._qp_osqp import raise_if_interrupted
from .solvers import SOLVERS

__all__ = ["ConvexSubproblem", "get_subproblem", "reset_solver_state"]


class ConvexSubproblem:
    """The convex SCP subproblem in scaled variables ``d = du / u_max``, built once.

    ``minimize |P d + q|^2 + c^T d [+ sum_k inv_pos(a_k + G_k d)]``
    subject to ``lo <= d <= hi`` [and ``-rpos <= Gpos d <= rpos``, the position trust
    region], with every array a :class:`cvxpy.Parameter`.

    Parameters
    ----------
    p : int
        Number of variables (``3 n``).
    m : int
        Number of rows of ``P``.
    n_inv : int
        Number of ``inv_pos`` terms (0 for the QP models).
    n_pos : int
        Rows of the position trust region (0: none).
    """

    def __init__(self, p: int, m: int, n_inv: int = 0, n_pos: int = 0) -> None:
        self.p, self.m, self.n_inv, self.n_pos = p, m, n_inv, n_pos
        self.d = cp.Variable(p, name="d")
        self.P = cp.Parameter((m, p), name="P")
        self.q = cp.Parameter(m, name="q")
        self.c = cp.Parameter(p, name="c")
        self.lo = cp.Parameter(p, name="lo")
        self.hi = cp.Parameter(p, name="hi")
        obj = cp.sum_squares(self.P @ self.d + self.q) + self.c @ self.d
        if n_inv:
            self.a = cp.Parameter(n_inv, name="a")
            self.G = cp.Parameter((n_inv, p), name="G")
            obj = obj + cp.sum(cp.inv_pos(self.a + self.G @ self.d))
        self.constraints = [self.d >= self.lo, self.d <= self.hi]
        if n_pos:
            self.Gpos = cp.Parameter((n_pos, p), name="Gpos")
            self.rpos = cp.Parameter(n_pos, nonneg=True, name="rpos")
            self.constraints += [self.Gpos @ self.d >= -self.rpos,
                                 self.Gpos @ self.d <= self.rpos]
        self.problem = cp.Problem(cp.Minimize(obj), self.constraints)
        self._last: dict[str, np.ndarray] | None = None
        if not self.problem.is_dcp(dpp=True):  # type: ignore[call-arg]  # pragma: no cover
            raise RuntimeError("SCP subproblem is not DPP")

    def reset(self) -> None:
        """Drop the solver's warm-start cache (the compiled problem is kept)."""
        # CVXPY has no public call to forget a warm start; ``Problem._solver_cache`` is
        # the dict its QP interfaces read (checked against CVXPY 1.4 to 1.9)
        self.problem._solver_cache.clear()
        self._last = None

    def solve(self, values: dict[str, Any], solver: str, options: dict[str, Any]
              ) -> tuple[np.ndarray | None, str, float, float]:
        """Set parameter values and solve; returns ``(d or None, status, cvxpy_s, solver_s)``."""
        # CVXPY's OSQP interface, on a warm start where only the bound vector ``u``
        # changed (a rejected step: only the trust region shrinks), hands OSQP 1.x an
        # update that fails its data validation ("osqp_update_data_vec: Problem data
        # validation") and then reports the *previous* solution. Re-setting up the
        # solver in that case avoids the stale answer.
        same_model = self._last is not None and all(
            np.array_equal(values[k], self._last[k]) for k in ("P", "q", "c"))
        warm = not (solver.lower() == "osqp" and same_model)
        for name, v in values.items():
            getattr(self, name).value = v
        self._last = {k: np.array(values[k], copy=True) for k in ("P", "q", "c")}
        t0 = time.perf_counter()
        try:
            self.problem.solve(solver=solver.upper(), warm_start=warm, **options)
        except cp.error.SolverError:
            # CVXPY reports OSQP's "interrupted" status as a solver error; the raw result
            # it keeps for warm starts says whether a Ctrl-C caused it (checked against
            # CVXPY 1.9: ``_solver_cache["OSQP"] = (solver, data, results)``)
            cached = self.problem._solver_cache.get("OSQP")
            if solver.lower() == "osqp" and isinstance(cached, tuple) and len(cached) == 3:
                raise_if_interrupted(getattr(getattr(cached[2], "info", None),
                                             "status_val", None))
            return None, "solver_error", time.perf_counter() - t0, 0.0
        wall = time.perf_counter() - t0
        st = self.problem.solver_stats
        solver_s = float(st.solve_time) if st is not None and st.solve_time else 0.0
        status = str(self.problem.status)
        d = self.d.value
        if d is None or not np.all(np.isfinite(d)):
            return None, status, max(wall - solver_s, 0.0), solver_s
        return np.array(d, dtype=float), status, max(wall - solver_s, 0.0), solver_s


# One cache per thread: a CVXPY problem (its parameter values and solver cache) and
# an OSQP object must never be shared by two threads solving at once (threaded
# Dask workers, joblib's threading backend).
_LOCAL = threading.local()


def _cache() -> dict:
    c = getattr(_LOCAL, "subproblems", None)
    if c is None:
        c = _LOCAL.subproblems = {}
    return c


def reset_solver_state() -> None:
    """Forget every solver's warm-start state (the compiled CVXPY problems are kept).

    :func:`solve_scp` calls this on entry, so its result depends only on its inputs,
    not on what was solved before in the same process (a warm start changes the
    last digits of a subproblem's solution, which the ratio test can amplify).
    """
    for sub in _cache().values():
        sub.reset()


def get_subproblem(p: int, m: int, n_inv: int, solver: str,
                   n_pos: int = 0) -> ConvexSubproblem:
    """This thread's cached subproblem of this shape for this solver (compiled on first use)."""
    cache = _cache()
    if solver in SOLVERS and not SOLVERS.get(solver).via_cvxpy:
        key = (p, 0, 0, solver) if not n_pos else (p, 0, 0, solver, n_pos)
        if key not in cache:
            from ._qp_osqp import RawOSQPSubproblem

            cache[key] = RawOSQPSubproblem(p, n_pos)
        return cache[key]
    key = (p, m, n_inv, solver) if not n_pos else (p, m, n_inv, solver, n_pos)
    if key not in cache:
        cache[key] = ConvexSubproblem(p, m, n_inv, n_pos)
    return cache[key]
