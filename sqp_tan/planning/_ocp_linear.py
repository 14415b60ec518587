"""Dispatch of :meth:`ParticleOCP.evaluate <sqp_tan.planning.problem.ParticleOCP.evaluate>`
for linear dynamics: the compiled kernel, the NumPy adjoint, or the forward-mode
reference.

``ParticleOCP(..., backend=...)`` chooses:

- ``"auto"`` (default): ``"numba"`` for linear dynamics with a Fisher cost the
  kernel knows (:data:`sqp_tan.planning._ocp_kernel.KINDS`) when numba imports, else
  ``"numpy"`` for linear dynamics, else ``"reference"``;
- ``"numba"``: :func:`sqp_tan.planning._ocp_kernel.linear_ocp_kernel` (one compiled call:
  cost, adjoint gradient, ``ds`` and the exact Hessian);
- ``"numpy"``: :func:`sqp_tan.planning._ocp_adjoint.linear_ocp_numpy` (same algorithm in
  NumPy; the Hessian through :func:`sqp_tan.estimation.fisher.fisher_hessian`);
- ``"reference"``: the forward-mode NumPy code of :mod:`sqp_tan.estimation.fisher` (the only
  one for nonlinear dynamics and user models).

Both fast paths return the same :class:`~sqp_tan.planning.problem.OCPEvaluation` as the
reference, up to rounding (``info.dJ`` is ``None``: the tangents are not kept).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._typing import FloatArray
from ..errors import ParameterError
from ..estimation.fisher import (
    FisherInformation,
    fisher_hessian,
    linear_sensitivities,
    propagate_particles,
)

__all__ = ["BACKENDS", "numba_available", "resolve_backend", "LinearEvaluator"]

BACKENDS = ("auto", "numba", "numpy", "reference")

_NUMBA: list = []


def numba_available() -> bool:
    """Whether the compiled kernel imports (numba installed and working)."""
    if not _NUMBA:
        try:
            from . import _ocp_kernel  # noqa: F401
            _NUMBA.append(True)
        except ImportError:  # pragma: no cover - numba is a dependency
            _NUMBA.append(False)
    return _NUMBA[0]


def resolve_backend(ocp: Any, backend: str) -> str:
    """The evaluation path ``backend`` stands for on ``ocp`` (see the module docstring)."""
    if backend not in BACKENDS:
        raise ParameterError(f"backend must be one of {list(BACKENDS)}; got {backend!r}")
    linear = ocp.linear and hasattr(ocp.dynamics, "F") and hasattr(ocp.dynamics, "B")
    compiled = linear and numba_available()
    if compiled:
        from ._ocp_kernel import KINDS
        compiled = ocp.fisher_cost.name in KINDS
    if backend == "auto":
        return "numba" if compiled else ("numpy" if linear else "reference")
    if backend == "numba" and not compiled:
        raise ParameterError("backend 'numba' needs linear dynamics, numba and a Fisher "
                             f"cost among the compiled ones; cost {ocp.fisher_cost.name!r}")
    if backend == "numpy" and not linear:
        raise ParameterError("backend 'numpy' needs linear dynamics; use 'reference'")
    return backend


def numpy_fisher_hessian(ocp: Any, info: FisherInformation) -> np.ndarray:
    """The Fisher term's exact Hessian in ``u.ravel()`` by the NumPy recursion
    (:func:`~sqp_tan.estimation.fisher.fisher_hessian`) from ``ocp``'s Fisher
    information ``info``, zero-padded from the Fisher steps to ``(3n, 3n)``."""
    Hm, _ = fisher_hessian(ocp.dynamics, ocp.measurement, ocp.weights, info,
                           ocp.fisher_weights, ocp.beta, ocp.fisher_cost.dpsi,
                           ocp.fisher_cost.d2psi)
    p = 3 * ocp.fisher_steps
    H = np.zeros((3 * ocp.n, 3 * ocp.n))
    H[:p, :p] = Hm
    return H


def _c(a: ArrayLike) -> FloatArray:
    return np.ascontiguousarray(a, dtype=np.float64)


class LinearEvaluator:
    """Evaluates one :class:`~sqp_tan.planning.problem.ParticleOCP` with linear dynamics."""

    def __init__(self, ocp: Any, backend: str) -> None:
        self.ocp, self.backend = ocp, backend
        dyn = ocp.dynamics
        self.F, self.B, self.Q = _c(dyn.F), _c(dyn.B), _c(dyn.Q)
        n, m = ocp.n, ocp.fisher_steps
        self.S = linear_sensitivities(self.F, self.B, n)
        self.Sm = self.S if m == n else linear_sensitivities(self.F, self.B, m)
        lay = ocp.layout
        self.hor = lay.horizontal_index
        self.midx = np.asarray(lay.measured, dtype=np.int64)
        self.C = _c(self.S[1:m + 1, self.hor, :3 * m])
        self.Sn = _c(self.S[-1])
        self.sel = np.flatnonzero(ocp.fisher_weights > 0).astype(np.int64)
        self._last: tuple | None = None

    def _terrain(self, u: np.ndarray, X: np.ndarray,
                 derivatives: bool) -> tuple[np.ndarray, Any]:
        """Terrain gradients (and Hessians) at the particles of steps 1..m; those of the
        last call are reused at the same ``u`` (a trial point then its fused Hessian)."""
        ocp = self.ocp
        mk, ns = (ocp.fisher_steps if ocp.beta > 0 else 0), X.shape[1]
        key = u.tobytes()
        last = self._last
        if last is not None and last[0] == key and (last[2] is not None or not derivatives):
            return last[1], (last[2] if derivatives else np.zeros((mk, ns, 2, 2)))
        if mk == 0:
            return np.zeros((0, ns, 2)), np.zeros((0, ns, 2, 2))
        out = ocp.measurement.terrain.evaluate(X[1:mk + 1, :, self.hor],
                                               order=2 if derivatives else 1)
        g = _c(out[1])
        hess = _c(out[2]) if derivatives else None
        self._last = (key, g, hess)
        return g, (hess if derivatives else np.zeros((mk, ns, 2, 2)))

    def __call__(self, u: np.ndarray, derivatives: bool,
                 hessian: bool = False) -> tuple[dict[str, Any], np.ndarray | None]:
        """``(fields, H_fisher (3n, 3n) or None)`` at ``u (n, 3)``: the keyword
        arguments of :class:`~sqp_tan.planning.problem.OCPEvaluation` and the Hessian."""
        ocp = self.ocp
        m = ocp.fisher_steps
        X, _ = propagate_particles(ocp.dynamics, ocp.particles, ocp.noise, u,
                                   sensitivities=False)
        res = X[-1] - ocp.target
        fisher_on = ocp.beta > 0
        g, hess = self._terrain(u, X, derivatives or hessian)
        wR = _c(ocp.weights / ocp.measurement.R)
        args = (self.F, self.Q, _c(ocp.J0), _c(ocp.fisher_weights))
        C = self.C if fisher_on else np.zeros((0, 2, 0))
        out = None
        if self.backend == "numba":
            out = self._kernel(args, wR, g, hess, C, u, X, res, derivatives, hessian)
        if out is None:  # the NumPy adjoint (also when the kernel met a non-PD matrix)
            s, fisher, control, terminal, grad, ds, J, dJ = self._numpy(
                args, wR, g, hess, C, u, res, derivatives or hessian)
            H = None
        else:
            s, fisher, control, terminal, grad, ds, J, H = out
            dJ = None
        if not fisher_on:
            s = np.zeros(m)
            if derivatives:
                ds = np.zeros((m, 3 * ocp.n))
        info = None
        if fisher_on:
            info = self._info(J, X[:m + 1], ds, g, hess if derivatives else None)
            if hessian and dJ is not None:
                H = self._numpy_hessian(FisherInformation(
                    J=info.J, trace=info.trace, dJ=dJ, trace_jac=info.trace_jac, X=info.X,
                    S=self.Sm, terrain_hess=hess, terrain_grad=g))
        if hessian and H is None:
            H = np.zeros((3 * ocp.n, 3 * ocp.n))
        fields = dict(u=u, cost=control + terminal + fisher, control=control,
                      terminal=terminal, fisher=fisher, s=np.asarray(s, float),
                      ds=ds if derivatives else None, grad=grad if derivatives else None,
                      terminal_residual=res, terminal_jac=self.Sn if derivatives else None,
                      info=info)
        return fields, H

    def _kernel(self, args: tuple[np.ndarray, ...], wR: np.ndarray, g: np.ndarray,
                hess: np.ndarray, C: np.ndarray, u: np.ndarray, X: np.ndarray,
                res: np.ndarray, derivatives: bool, hessian: bool) -> tuple[Any, ...] | None:
        """The compiled call; ``None`` when it met a matrix that is not positive definite."""
        from . import _ocp_kernel as kernel

        ocp = self.ocp
        head = (*args, self.sel, self.midx, kernel.KINDS[ocp.fisher_cost.name],
                float(ocp.beta), wR, g, hess)
        tail = (_c(u.ravel()), float(ocp.alpha), float(ocp.gamma), _c(ocp.weights), _c(res),
                self.Sn)
        H = None
        if hessian:
            T3 = (_c(ocp.measurement.terrain.third_derivatives(X[1:g.shape[0] + 1, :, self.hor]))
                  if g.shape[0] else np.zeros((0, X.shape[1], 2, 2, 2)))
            st, s, fisher, control, terminal, grad, ds, H, _, J = kernel.linear_ocp_hessian(  # type: ignore[call-arg]
                *head, T3, C, *tail)
        else:
            st, s, fisher, control, terminal, grad, ds, J = kernel.linear_ocp_kernel(  # type: ignore[call-arg]
                *head, C, *tail, derivatives, derivatives)
        if st != 0:
            return None
        return (s, fisher, control, terminal, grad if derivatives else None,
                ds if derivatives else None, J, H if hessian else None)

    def _numpy(self, args: Any, wR: np.ndarray, g: np.ndarray,
               hess: np.ndarray | None, C: np.ndarray, u: np.ndarray, res: np.ndarray,
               derivatives: bool) -> tuple[Any, ...]:
        from ._ocp_adjoint import linear_ocp_numpy

        ocp = self.ocp
        return linear_ocp_numpy(*args, ocp.fisher_cost, float(ocp.beta), wR, g, hess, C,  # type: ignore[call-arg]
                                u.ravel(), float(ocp.alpha), float(ocp.gamma), ocp.weights,
                                res, self.Sn, derivatives, derivatives, self.midx)

    def _numpy_hessian(self, info: FisherInformation) -> np.ndarray:
        return numpy_fisher_hessian(self.ocp, info)

    def _info(self, J: np.ndarray, X: np.ndarray, ds: np.ndarray | None, g: np.ndarray,
              hess: np.ndarray | None) -> FisherInformation:
        ocp = self.ocp
        m = ocp.fisher_steps
        trace = np.einsum("kaa,a->k", J, ocp.fisher_weights)
        tj = None
        if ds is not None and ocp.fisher_cost.name == "trace":
            tj = np.zeros((m + 1, 3 * m))
            tj[1:] = ds[:, :3 * m]
            tj = tj.reshape(m + 1, m, 3)
        return FisherInformation(J=J, trace=trace, dJ=None, trace_jac=tj, X=X,
                                 S=self.Sm if ds is not None else None,
                                 terrain_hess=hess, terrain_grad=g)
