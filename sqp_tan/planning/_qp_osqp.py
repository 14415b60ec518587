"""A raw-OSQP fast path for the QP models of the SCP subproblem.

The subproblem of :mod:`sqp_tan.planning.scp` in scaled variables ``d``::

    minimize |P d + q|^2 + c^T d   subject to  lo <= d <= hi

is handed to OSQP directly as ``1/2 d^T (2 P^T P) d + (2 P^T q + c)^T d`` with
the identity as constraint matrix (and, for the position trust region, the rows
``-r <= Gpos d <= r`` below it). The sparse structure (the upper triangle of
a dense ``p x p`` matrix) is built once with :mod:`scipy.sparse`; each
iteration updates the solver object in place: the vectors ``q, l, u`` always
together, and the matrix values ``Px`` only when they changed. This bypasses
CVXPY's canonicalisation on every solve while solving the very same QP, so the
SCP iterates agree with the CVXPY path to solver tolerance.

>>> import numpy as np
>>> sub = RawOSQPSubproblem(2)
>>> vals = dict(P=np.eye(2), q=np.array([-2.0, 0.5]), c=np.zeros(2),
...             lo=-np.ones(2), hi=np.ones(2))
>>> d, status, _, _ = sub.solve(vals, "osqp-raw", {})
>>> status, np.round(d, 6)
('optimal', array([ 1. , -0.5]))
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

__all__ = ["RawOSQPSubproblem"]

_STATUS = {1: "optimal", 2: "optimal_inaccurate"}
OSQP_SIGINT = 10  # osqp.SolverStatus.OSQP_SIGINT (OSQP >= 1.0): a Ctrl-C during the solve


def raise_if_interrupted(status_val: Any) -> None:
    """Raise ``KeyboardInterrupt`` when OSQP reports that a SIGINT arrived during its solve.

    OSQP (built with its interrupt listener, as the PyPI wheels are) replaces the
    SIGINT handler while it iterates and, on Ctrl-C, stops and returns the status
    ``OSQP_SIGINT`` instead of letting Python raise ``KeyboardInterrupt``: the
    signal never reaches the interpreter. Without this check a Ctrl-C that lands in
    a QP solve would be taken for a failed subproblem and the campaign would go on
    (and exit 0).
    """
    if status_val is not None and int(status_val) == OSQP_SIGINT:
        raise KeyboardInterrupt("interrupted during an OSQP solve")


class RawOSQPSubproblem:
    """The box-constrained least-squares QP solved by an ``osqp.OSQP`` object kept alive.

    Parameters
    ----------
    p : int
        Number of (scaled) decision variables.
    n_pos : int
        Rows of the position trust region ``|Gpos d| <= rpos`` (0: none; then the
        values need no ``Gpos``, ``rpos``).
    """

    def __init__(self, p: int, n_pos: int = 0) -> None:
        self.p, self.n_pos = p, n_pos
        iu = np.triu_indices(p)
        # column-major (CSC) order of the upper triangle
        order = np.lexsort((iu[0], iu[1]))
        self._rows, self._cols = iu[0][order], iu[1][order]
        self._solver: Any = None
        self._Px: np.ndarray | None = None
        self._Ax: np.ndarray | None = None
        self._x: np.ndarray | None = None
        self._y: np.ndarray | None = None
        # (P, q, c, H, g, Px) of the last solve: the same P, q, c objects (the SCP's
        # model after a rejected step, never modified in place) reuse H, g and Px
        self._model: tuple | None = None
        self.last_duals: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        """Forget the OSQP object and its warm start; the next solve sets up afresh."""
        self._solver = None
        self._Px = self._Ax = None
        self._x = self._y = None
        self._model = None

    def _matrix(self, H: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((H[self._rows, self._cols], (self._rows, self._cols)),
                             shape=(self.p, self.p))

    def _constraint_values(self, Gpos: np.ndarray | None) -> np.ndarray:
        """The CSC values of ``[I; Gpos]`` (dense ``Gpos`` block): per column, the
        identity's entry then the rows of ``Gpos``."""
        return np.column_stack([np.ones(self.p), np.asarray(Gpos, float).T]).ravel()

    def _constraint_matrix(self, Ax: np.ndarray | None) -> sp.csc_matrix:
        """The constraint matrix: the identity, or ``[I; Gpos]`` with values ``Ax``."""
        if Ax is None:
            return sp.identity(self.p, format="csc")
        A = sp.csc_matrix(np.vstack([np.eye(self.p), np.ones((self.n_pos, self.p))]))
        A.data = Ax.copy()
        return A

    def solve(self, values: dict[str, Any], solver: str, options: dict[str, Any]
              ) -> tuple[np.ndarray | None, str, float, float]:
        """Solve for ``values`` (``P, q, c, lo, hi``, and ``Gpos, rpos`` with ``n_pos``);
        returns ``(d, status, setup_s, solve_s)``.

        ``setup_s`` is the time spent outside OSQP's own solve (forming ``P^T P``,
        updating the solver object), ``solve_s`` OSQP's reported solve time.
        """
        import osqp

        t0 = time.perf_counter()
        P, q, c = values["P"], values["q"], values["c"]
        lo, hi = values["lo"], values["hi"]
        Ax = self._constraint_values(values["Gpos"]) if self.n_pos else None
        if self.n_pos:
            r = np.asarray(values["rpos"], float)
            lo, hi = np.concatenate([lo, -r]), np.concatenate([hi, r])
        mo = self._model
        if mo is not None and mo[0] is P and mo[1] is q and mo[2] is c:
            H, g, Px = mo[3:]       # the same model (a rejected step): only the box moved
        else:
            H = 2.0 * (P.T @ P)
            g = 2.0 * (P.T @ q) + c
            Px = H[self._rows, self._cols]
            self._model = (P, q, c, H, g, Px)
        opts = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=50_000, verbose=False,
                    polishing=False)
        opts.update({k: v for k, v in options.items() if k != "polish"})
        if self._solver is None:
            self._solver = osqp.OSQP()
            self._solver.setup(self._matrix(H), g, self._constraint_matrix(Ax), lo, hi,
                               **opts)
        else:
            kw = dict(q=g, l=lo, u=hi)
            if not np.array_equal(Px, self._Px):  # type: ignore[arg-type]
                kw["Px"] = Px
            if Ax is not None and not np.array_equal(Ax, self._Ax):  # type: ignore[arg-type]
                kw["Ax"] = Ax
            self._solver.update(**kw)
            if self._x is not None:
                self._solver.warm_start(x=self._x, y=self._y)
        self._Px, self._Ax = Px, Ax
        t1 = time.perf_counter()
        res = self._solver.solve(raise_error=False)
        t2 = time.perf_counter()
        raise_if_interrupted(res.info.status_val)
        status = _STATUS.get(int(res.info.status_val), str(res.info.status))
        solve_s = float(res.info.solve_time or (t2 - t1))
        overhead = (t1 - t0) + max((t2 - t1) - solve_s, 0.0)
        if res.x is None or not np.all(np.isfinite(res.x)) or status not in _STATUS.values():
            self._x = self._y = None
            return None, status, overhead, solve_s
        self._x = np.array(res.x)
        self._y = y = np.array(res.y)
        # y > 0: upper bound active, y < 0: lower bound active (OSQP convention); the
        # first p rows are the box, the rest the position trust region
        self.last_duals = (np.maximum(-y, 0.0), np.maximum(y, 0.0))
        return np.array(res.x, dtype=float), status, overhead, solve_s
