"""The convex SCP subproblem and the convex models of the true cost (internal layer of
:mod:`sqp_tan.scp`).

:class:`ConvexSubproblem` is the CVXPY problem, built **once** per shape with
``cvxpy.Parameter`` s (DPP) and re-solved with new values; the raw-OSQP fast
path (:mod:`sqp_tan.qp_osqp`) solves the same QPs without CVXPY. Both are cached
per thread (:func:`get_subproblem`) and their warm-start state is dropped by
:func:`reset_solver_state`. :class:`ConvexModel` builds the model's data
(``P, q, c`` and, for ``inv-pos``, ``a, G``) at a nominal point, in the scaled
variable ``d = du / u_max`` and scaled by the current true cost.

>>> sub = get_subproblem(4, 6, 0, "clarabel")
>>> sub.problem.is_dcp(dpp=True)
True
"""

from __future__ import annotations

import threading
import time

import cvxpy as cp
import numpy as np
import scipy.linalg

from .errors import ParameterError

__all__ = ["ConvexSubproblem", "ConvexModel", "get_subproblem", "reset_solver_state",
           "RAW_SOLVERS"]

#: solvers that bypass CVXPY (see :mod:`sqp_tan.qp_osqp`); QP models only
RAW_SOLVERS = ("osqp-raw",)


class ConvexSubproblem:
    """The convex SCP subproblem in scaled variables ``d = du / u_max``, built once.

    ``minimize |P d + q|^2 + c^T d [+ sum_k inv_pos(a_k + G_k d)]``
    subject to ``lo <= d <= hi``, with every array a :class:`cvxpy.Parameter`.

    Parameters
    ----------
    p : int
        Number of variables (``3 n``).
    m : int
        Number of rows of ``P``.
    n_inv : int
        Number of ``inv_pos`` terms (0 for the QP models).
    """

    def __init__(self, p: int, m: int, n_inv: int = 0) -> None:
        self.p, self.m, self.n_inv = p, m, n_inv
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
        self.problem = cp.Problem(cp.Minimize(obj), self.constraints)
        self._last = None
        if not self.problem.is_dcp(dpp=True):  # pragma: no cover - guarded by a test
            raise RuntimeError("SCP subproblem is not DPP")

    def reset(self) -> None:
        """Drop the solver's warm-start cache (the compiled problem is kept)."""
        self.problem._solver_cache.clear()
        self._last = None

    def solve(self, values: dict, solver: str, options: dict):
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


def get_subproblem(p: int, m: int, n_inv: int, solver: str) -> ConvexSubproblem:
    """This thread's cached subproblem of this shape for this solver (compiled on first use)."""
    cache = _cache()
    if solver in RAW_SOLVERS:
        key = (p, 0, 0, solver)
        if key not in cache:
            from .qp_osqp import RawOSQPSubproblem

            cache[key] = RawOSQPSubproblem(p)
        return cache[key]
    key = (p, m, n_inv, solver)
    if key not in cache:
        cache[key] = ConvexSubproblem(p, m, n_inv)
    return cache[key]


class ConvexModel:
    """The convex model of the true cost at one nominal point (numpy data and value).

    Parameters
    ----------
    ocp : ParticleOCP
        The problem.
    ev : OCPEvaluation
        The true cost, its terms and derivatives at the nominal point.
    model : str
        The Fisher model (:data:`sqp_tan.scp.FISHER_MODELS`).
    B : numpy.ndarray or None
        The quasi-Newton estimate of the Fisher Hessian (``hessian``, ``bfgs``).
    """

    def __init__(self, ocp, ev, model: str, B: np.ndarray | None) -> None:
        sig = ocp.u_max
        c0 = max(abs(ev.cost), 1e-12)
        self.c0, self.sig = c0, sig
        p = 3 * ocp.n
        rows = [np.sqrt(ocp.alpha / c0) * sig * np.eye(p)]
        qs = [np.sqrt(ocp.alpha / c0) * ev.u.ravel()]
        if ocp.linear:
            r = ocp.weights @ ev.terminal_residual
            rows.append(np.sqrt(ocp.gamma / c0) * sig * ev.terminal_jac)
            qs.append(np.sqrt(ocp.gamma / c0) * r)
        else:
            sw = np.sqrt(ocp.gamma * ocp.weights / c0)
            rows.append((sw[:, None, None] * sig * ev.terminal_jac).reshape(-1, p))
            qs.append((sw[:, None] * ev.terminal_residual).ravel())
        c = np.zeros(p)
        self.a = self.G = None
        if ocp.beta > 0:
            fc = ocp.fisher_cost
            s, ds = ev.s, ev.ds
            if model == "inv-pos":
                if not fc.inv_pos:
                    raise ParameterError(
                        f"fisher_model 'inv-pos' needs psi(s) = 1/s; cost {fc.name!r} is not")
                k = c0 / ocp.beta
                self.a = k * s
                self.G = k * sig * ds
            else:
                c = (ocp.beta / c0) * sig * (fc.dpsi(s) @ ds)
                if model == "gauss-newton":
                    w2 = np.clip(ocp.beta * fc.d2psi(s), 0.0, None)
                    rows.append(np.sqrt(w2 / (2 * c0))[:, None] * sig * ds)
                    qs.append(np.zeros(s.shape[0]))
                elif model == "bfgs":
                    rows.append(_psd_factor(B) * sig / np.sqrt(2 * c0))
                    qs.append(np.zeros(p))
        self.P = np.vstack(rows)
        self.q = np.concatenate(qs)
        self.c = c
        if model in ("hessian", "exact") and ocp.beta > 0:
            # total model Hessian: exact control/terminal curvature plus the SR1
            # estimate of the Fisher Hessian (which may be indefinite), projected onto
            # the PSD cone as a whole; the gradient is the true one.
            g = ev.grad
            Hq = 2.0 * (self.P.T @ self.P) / sig**2 * c0   # curvature in u of the rows
            H = Hq + B
            self.P = _psd_factor(H, floor=1e-9 * max(np.abs(np.diag(Hq)).max(), 1e-300)) \
                * sig / np.sqrt(2 * c0)
            self.q = np.zeros(self.P.shape[0])
            self.c = sig * g / c0

    def value(self, d: np.ndarray) -> float:
        """Model cost (scaled by ``1/c0``) at the scaled step ``d``, constants dropped."""
        r = self.P @ d + self.q
        v = float(r @ r + self.c @ d)
        if self.a is not None:
            t = self.a + self.G @ d
            v += float(np.sum(1.0 / t)) if np.all(t > 0) else np.inf
        return v


def _psd_factor(B: np.ndarray, floor: float | None = None) -> np.ndarray:
    """``R`` with ``R^T R = B``, or, with ``floor``, the PSD projection of B with
    eigenvalues clipped at ``floor`` (Cholesky when B is PD and no floor is given)."""
    if floor is None:
        try:
            return np.linalg.cholesky(B).T
        except np.linalg.LinAlgError:
            floor = 0.0
    # scipy's LAPACK driver: numpy.linalg.eigh was measured 100x slower (30 ms vs
    # 0.3 ms) on these graded 60 x 60 matrices on this machine
    lam, V = scipy.linalg.eigh(0.5 * (B + B.T), driver="evr", check_finite=False)
    return (V * np.sqrt(np.clip(lam, floor, None))).T


def _sr1_update(B, s, y):
    """Symmetric rank-one update (Nocedal & Wright eq. 6.24), skipped when unstable (6.26)."""
    r = y - B @ s
    den = float(r @ s)
    if abs(den) < 1e-8 * np.linalg.norm(s) * np.linalg.norm(r) or den == 0.0:
        return B
    return B + np.outer(r, r) / den


def _gn_matrix(ocp, ev) -> np.ndarray:
    fc = ocp.fisher_cost
    w2 = np.clip(ocp.beta * fc.d2psi(ev.s), 0.0, None)
    B = (ev.ds.T * w2) @ ev.ds
    scale = max(np.trace(B) / B.shape[0], 1e-12 * ocp.alpha)
    return B + 1e-8 * scale * np.eye(B.shape[0])


def _bfgs_update(B, s, y):
    """Damped BFGS update (Powell 1978; Nocedal & Wright, Procedure 18.2)."""
    Bs = B @ s
    sBs = float(s @ Bs)
    if sBs <= 0:
        return B
    sy = float(s @ y)
    if sy < 0.2 * sBs:
        theta = 0.8 * sBs / (sBs - sy)
        y = theta * y + (1 - theta) * Bs
        sy = float(s @ y)
    if sy <= 1e-300:
        return B
    B = B - np.outer(Bs, Bs) / sBs + np.outer(y, y) / sy
    return 0.5 * (B + B.T)


def _fisher_grad(ocp, ev):
    return ocp.beta * (ocp.fisher_cost.dpsi(ev.s) @ ev.ds)
