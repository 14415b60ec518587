"""Parts of the marginalised particle filter (internal): the linear-model check, a
PSD pseudo-inverse and the tempering stages."""

from __future__ import annotations

import numpy as np

from .._validation import as_array
from ..errors import ParameterError, ShapeError
from ._weights import TemperingStages
from ._weights import ess_of as _ess_of

__all__ = ["check_linear", "pinv_psd", "MPFStages"]


def pinv_psd(C: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """Pseudo-inverse of a small PSD matrix (eigenvalues below ``rtol * max`` dropped)."""
    lam, V = np.linalg.eigh(0.5 * (C + C.T))
    keep = lam > rtol * max(float(lam.max()), 0.0)
    return (V[:, keep] / lam[keep]) @ V[:, keep].T


def check_linear(dynamics) -> tuple[np.ndarray, np.ndarray]:
    """``(F, B)`` of linear dynamics, or a ParameterError saying why not."""
    name = type(dynamics).__name__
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

    def __init__(self, mpf, z: float, xn, ml, P, r,
                 prior_scale) -> None:
        self.mpf, self.z, self.prior_scale = mpf, z, prior_scale
        self.xn, self.ml, self.P, self.r = xn, ml, P, r

    def ess_rest(self, lw, remaining):
        return _ess_of(lw + self.mpf._loglik(self.r, self.P[0, 0], remaining))

    def ess_search(self, lw):
        r, p00 = self.r, self.P[0, 0]
        return lambda p: _ess_of(lw + self.mpf._loglik(r, p00, p))

    def tempered(self, lw, phi):
        return lw + self.mpf._loglik(self.r, self.P[0, 0], phi)

    def move(self, phi, lw):
        mpf = self.mpf
        ml, self.P = mpf._kalman(self.r, self.ml, self.P, phi)
        self.xn, self.ml, flo = mpf._resample_move(self.xn, ml, self.P, lw, self.prior_scale)
        self.r = mpf._residual(self.z, self.xn, self.ml)
        return flo
