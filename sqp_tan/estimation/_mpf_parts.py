"""Parts of the marginalised particle filter (internal): the linear-model check, a
PSD pseudo-inverse and the tempering stages."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .._validation import as_array
from ..errors import ParameterError, ShapeError
from ..world.state_layout import state_layout
from ._local_kernel import batched_sqrt_psd, local_cov, local_moments
from ._weights import TemperingStages
from ._weights import ess_of as _ess_of

#: the indices of the sampled (nonlinear) part, the horizontal position
_N = [0, 1]

__all__ = ["check_linear", "pinv_psd", "MPFStages", "mh_resample_move", "local_move"]


def pinv_psd(C: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """Pseudo-inverse of a small PSD matrix (eigenvalues below ``rtol * max`` dropped)."""
    lam, V = np.linalg.eigh(0.5 * (C + C.T))
    keep = lam > rtol * max(float(lam.max()), 0.0)
    return (V[:, keep] / lam[keep]) @ V[:, keep].T


def check_linear(dynamics: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(F, B)`` of linear dynamics, or a ParameterError saying why not."""
    name = type(dynamics).__name__
    lay = state_layout(dynamics)
    if not lay.is_default():
        raise ParameterError(
            "the marginalised particle filter needs the 6-state position-velocity layout "
            f"(x1, x2, x3, v1, v2, v3); {name} has the state {', '.join(lay.names)}. Use the "
            "regularised particle filter (estimator 'pf') for this model.")
    if not bool(getattr(dynamics, "is_linear", False)):
        raise ParameterError(
            f"the marginalised particle filter needs dynamics that are linear in the "
            f"altitude and velocity (x3, v1, v2, v3); {name} is not (is_linear is false). "
            "Use the regularised particle filter (estimator 'pf') for this model.")
    F = getattr(dynamics, "F", None)
    B = getattr(dynamics, "B", None)
    try:
        F = as_array("dynamics.F", F, (6, 6))
        B = as_array("dynamics.B", B, (6, 3))
    except ShapeError as exc:
        raise ParameterError(
            f"the marginalised particle filter needs linear dynamics with matrices F (6, 6) "
            f"and B (6, 3); {name}: {exc}") from exc
    # the model must really be x' = F x + B u: probe step() at fixed points
    xs = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [1e3, -2e3, 1.5e3, 50.0, -20.0, 3.0],
                   [-7e2, 3e2, 9e2, -30.0, 40.0, -5.0]])
    us = np.array([[0.0, 0.0, 0.0], [1.0, -2.0, 0.5], [-3.0, 0.25, 2.0]])
    for x, u in zip(xs, us, strict=True):
        got = np.asarray(dynamics.step(x, u), dtype=np.float64)
        want = F @ x + B @ u
        if got.shape != (6,) or not np.allclose(got, want, rtol=1e-9, atol=1e-9):
            raise ParameterError(
                f"{name}.step(x, u) differs from F x + B u although is_linear is true; the "
                "marginalised particle filter would be wrong. Use the estimator 'pf'.")
    return F, B


class MPFStages(TemperingStages):
    """The marginalised filter's tempering stages: each applies ``phi`` of the
    likelihood to the weights and to the linear part (a Kalman update), then
    resamples and jitters the nonlinear part."""

    def __init__(self, mpf: Any, z: float, xn: np.ndarray, ml: np.ndarray, P: np.ndarray,
                 r: np.ndarray, prior_scale: np.ndarray) -> None:
        self.mpf, self.z, self.prior_scale = mpf, z, prior_scale
        self.xn, self.ml, self.P, self.r = xn, ml, P, r

    def ess_rest(self, lw: np.ndarray, remaining: float) -> float:
        return _ess_of(lw + self.mpf._loglik(self.r, self.P[0, 0], remaining))

    def ess_search(self, lw: np.ndarray) -> Callable[[float], float]:
        r, p00 = self.r, self.P[0, 0]
        return lambda p: _ess_of(lw + self.mpf._loglik(r, p00, p))

    def tempered(self, lw: np.ndarray, phi: float) -> np.ndarray:
        return lw + self.mpf._loglik(self.r, self.P[0, 0], phi)

    def move(self, phi: float, lw: np.ndarray) -> bool:
        mpf = self.mpf
        ml, self.P = mpf._kalman(self.r, self.ml, self.P, phi)
        self.xn, self.ml, flo = mpf._resample_move(self.xn, ml, self.P, lw, self.prior_scale)
        self.r = mpf._residual(self.z, self.xn, self.ml)
        return flo


def mh_resample_move(self: Any, z: float, xn: np.ndarray, ml: np.ndarray, P: np.ndarray,
                     w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For the filter ``self``: resample, then ``mh_steps`` Metropolis-Hastings moves of
    each ``xn``.

    The target of particle ``i`` is its position's full conditional given its
    own past, ``N(xn; mu_i, Nn) N(z; h(xn) + C ml_pred(xn), P_pred00 + R)``,
    ``ml_pred`` linear in ``xn`` (the prediction's ``zeta`` term): a move that
    leaves the marginal posterior of the paths invariant. An accepted ``xn``
    gets its Kalman mean recomputed. Without a past (after ``initialize`` or
    ``set_particles``) only the resampling is done.
    """
    n = xn.shape[0]
    idx = self._resample(w / w.sum(), self.rng, n)
    xr, mr = np.take(xn, idx, axis=0), np.take(ml, idx, axis=0)
    past = self._past
    if past is None:
        return xr, mr
    c, mu, b = past["c"][idx], past["mu"][idx], past["b"][idx]
    G2, Ninv, Ln, Pp = past["G2"], past["Ninv"], past["Ln"], past["P_pred"]
    S = Pp[0, 0] + self._R
    K = Pp[:, 0] / S

    def log_target(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ml_pred = b + (x - c) @ G2.T
        r = self._residual(z, x, ml_pred)
        d = x - mu
        lt = -0.5 * np.einsum("ni,ij,nj->n", d, Ninv, d) - 0.5 * r * r / S
        return np.where(np.isfinite(lt), lt, -np.inf), ml_pred, r

    lt, _, _ = log_target(xr)
    for _ in range(self.options.mh_steps):
        prop = xr + self.rng.standard_normal((n, Ln.shape[1])) @ Ln.T
        lt_p, ml_pred, r = log_target(prop)
        acc = np.log(self.rng.random(n)) < lt_p - lt
        xr = np.where(acc[:, None], prop, xr)
        mr = np.where(acc[:, None], ml_pred + np.where(np.isfinite(r), r, 0.0)[:, None] * K,
                      mr)
        lt = np.where(acc, lt_p, lt)
        self._diag["mh_accepted"] = self._diag.get("mh_accepted", 0) + int(acc.sum())
        self._diag["mh_proposed"] = self._diag.get("mh_proposed", 0) + n
    return xr, mr

def local_move(self: Any, xn: np.ndarray, ml: np.ndarray, w: np.ndarray, Cn: np.ndarray,
               idx: np.ndarray, xr: np.ndarray, mr: np.ndarray, h: float,
               scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For the filter ``self``, ``bandwidth="local"``: shrink and jitter each copy's ``xn`` with its
    parent's neighbourhood moments, its ``m`` moved by the local regression
    ``G = C_mn C_n^+`` of that neighbourhood
    (:mod:`sqp_tan.estimation._local_kernel`)."""
    opt = self.options
    inv, nbr, wn, mu = local_moments(xn, w, Cn, idx, opt.local_k)
    xs, ms = xn[nbr], ml[nbr]
    Cl = local_cov(xs, xs, wn, mu, mu)
    Cl[:, [0, 1], [0, 1]] += (opt.jitter_floor * scale[_N]) ** 2
    G = local_cov(ms, xs, wn, np.einsum("uk,ukd->ud", wn, ms), mu) @ np.linalg.pinv(Cl)
    new = xr
    if opt.shrinkage and h < 1.0:
        a = math.sqrt(1.0 - h * h)
        new = a * xr + (1.0 - a) * mu[inv]
    L = batched_sqrt_psd(Cl)
    new = new + h * np.einsum("nij,nj->ni", L[inv], self.rng.standard_normal(xr.shape))
    return new, mr + np.einsum("nij,nj->ni", G[inv], new - xr)
