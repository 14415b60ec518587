"""The Fisher-cost variants of the planner's objective and their registry (internal;
published in :mod:`sqp_tan.planning.problem`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .._typing import FloatArray, IntArray
from ..registry import Registry


@dataclass(frozen=True)
class FisherCost:
    """A Fisher-cost variant ``psi(s(J))`` for the term ``beta * psi(s(J_k))``.

    ``s`` is the scalar the SCP linearises in the controls, ``psi`` a scalar
    function whose derivatives give the Gauss-Newton model
    ``psi(s) + psi'(s) ds + psi''(s) ds^2 / 2`` (convex when ``psi'' >= 0``).

    Attributes
    ----------
    name : str
    scalar : callable ``(J (..., 6, 6), w (6,)) -> s (...)``
    scalar_grad : callable ``(J, w) -> ds/dJ (..., 6, 6)``
    psi, dpsi, d2psi : callable ``s -> value``
    inv_pos : bool
        True when ``psi(s) = 1/s``, so the ``inv-pos`` (SOCP) model applies.
    weighted_trace : bool
        True when ``s(J) = tr(diag(w) J)``, linear in ``J``: the Fisher recursion's
        own trace and its control Jacobian then serve as ``s`` and ``ds``, and the
        exact Hessian of the term exists (:attr:`ParticleOCP.supports_exact_hessian`).
    """

    name: str
    scalar: Callable
    scalar_grad: Callable
    psi: Callable
    dpsi: Callable
    d2psi: Callable
    inv_pos: bool = False
    description: str = ""
    weighted_trace: bool = False


#: Registry ``name -> FisherCost`` of the Fisher-cost variants.
FISHER_COSTS = Registry("Fisher cost")


def register_fisher_cost(cost: FisherCost) -> FisherCost:
    """Add a :class:`FisherCost` to the registry under ``cost.name``."""
    if not isinstance(cost, FisherCost):
        raise TypeError("register_fisher_cost expects a FisherCost")
    return FISHER_COSTS.register(cost.name, cost)


def get_fisher_cost(name: str) -> FisherCost:
    """Look up a Fisher-cost variant; unknown names list the valid ones."""
    return FISHER_COSTS.get(name)


def _trace(J: FloatArray, w: FloatArray) -> FloatArray:
    return np.einsum("...aa,a->...", J, w)


def _trace_grad(J: FloatArray, w: FloatArray) -> FloatArray:
    return np.broadcast_to(np.diag(w), J.shape)


def _sel(w: FloatArray) -> IntArray:
    return np.flatnonzero(w > 0)


def _inv_trace(J: FloatArray, w: FloatArray) -> FloatArray:
    return _trace(np.linalg.inv(J), w)  # type: ignore[arg-type]


def _inv_trace_grad(J: FloatArray, w: FloatArray) -> FloatArray:
    P = np.linalg.inv(J)
    return -P @ np.diag(w) @ P


def _logdet(J: FloatArray, w: FloatArray) -> FloatArray:
    idx = _sel(w)
    P = np.linalg.inv(J)[..., idx[:, None], idx]
    return np.linalg.slogdet(P)[1]


def _logdet_grad(J: FloatArray, w: FloatArray) -> FloatArray:
    idx = _sel(w)
    P = np.linalg.inv(J)
    C = P[..., idx[:, None], idx]
    E = np.zeros(J.shape)
    E[..., idx[:, None], idx] = np.linalg.inv(C)
    return -P @ E @ P


register_fisher_cost(FisherCost(
    "trace", _trace, _trace_grad, lambda s: 1.0 / s, lambda s: -1.0 / s**2,
    lambda s: 2.0 / s**3, inv_pos=True, weighted_trace=True,
    description="beta / tr(diag(w) J): the paper's cost (eq. cout_fisher)"))
register_fisher_cost(FisherCost(
    "inv_trace", _inv_trace, _inv_trace_grad, lambda s: s, lambda s: np.ones_like(s),
    lambda s: np.zeros_like(s),
    description="beta tr(diag(w) J^-1): the 'natural' cost, the bound on the weighted MSE"))
register_fisher_cost(FisherCost(
    "logdet", _logdet, _logdet_grad, lambda s: s, lambda s: np.ones_like(s),
    lambda s: np.zeros_like(s),
    description="beta log det of the covariance bound of the coordinates with w > 0"))
