"""Exact Kalman filter for the linear-Gaussian special case (planar terrain).

Over a :class:`~sqp_tan.terrain.PlanarTerrain` ``h = h0 + a x1 + b x2`` the height
measurement ``z = x3 - h`` is linear, ``z = H x - h0 + eta`` with
``H = (-a, -b, 1, 0, 0, 0)``, so with the linear double integrator the Kalman
filter gives the exact posterior. The tests compare the particle filter and the
PCRB (:mod:`sqp_tan.fisher`) with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array, compact_repr, covariance, positive

__all__ = ["KalmanResult", "kalman_filter"]


@dataclass(frozen=True)
class KalmanResult:
    """Posterior means ``(T+1, n)`` and covariances ``(T+1, n, n)`` at k = 0..T."""

    mean: np.ndarray
    cov: np.ndarray

    @property
    def info(self) -> np.ndarray:
        """Information matrices ``cov^-1``, shape ``(T+1, n, n)``."""
        return np.linalg.inv(self.cov)

    def __repr__(self) -> str:
        return compact_repr(self)


def kalman_filter(F: ArrayLike, B: ArrayLike, Q: ArrayLike, H: ArrayLike, offset: float,
                  R: float, m0: ArrayLike, P0: ArrayLike, u: ArrayLike,
                  z: ArrayLike) -> KalmanResult:
    """Run the Kalman filter with an update at every step k = 0..T.

    Model: ``x[k+1] = F x[k] + B u[k] + xi``, ``z[k] = H x[k] + offset + eta``,
    ``xi ~ N(0, Q)``, ``eta ~ N(0, R)``, ``x[0] ~ N(m0, P0)``. ``u`` has shape
    ``(T, nu)`` and ``z`` shape ``(T+1,)``; a NaN ``z[k]`` skips that update.

    Parameters
    ----------
    F, B : array_like
        State transition ``(n, n)`` and input ``(n, nu)`` matrices.
    Q : array_like (n, n)
        Process-noise covariance (PSD, may be singular).
    H : array_like (n,)
        Measurement row.
    offset : float
        Constant added to the measurement.
    R : float
        Measurement-noise variance.
    m0, P0 : array_like
        Prior mean ``(n,)`` and covariance ``(n, n)``.
    u : array_like (T, nu)
        Controls.
    z : array_like (T+1,)
        Measurements at k = 0..T.

    Returns
    -------
    KalmanResult
    """
    F = as_array("F", F)
    n = F.shape[0]
    B = as_array("B", B, (n, None))
    Q = covariance("Q", Q, n)
    H = as_array("H", H, (n,))
    R = positive("R", R)
    m = as_array("m0", m0, (n,))
    P = covariance("P0", P0, n)
    u = as_array("u", u, (None, B.shape[1]))
    z = as_array("z", z, (u.shape[0] + 1,), finite=False)
    means, covs = [], []
    for k in range(z.shape[0]):
        if k > 0:
            m = F @ m + B @ u[k - 1]
            P = F @ P @ F.T + Q
        if np.isfinite(z[k]):
            S = H @ P @ H + R
            K = P @ H / S
            m = m + K * (z[k] - H @ m - offset)
            IKH = np.eye(n) - np.outer(K, H)
            P = IKH @ P @ IKH.T + R * np.outer(K, K)  # Joseph form
        P = 0.5 * (P + P.T)
        means.append(m.copy())
        covs.append(P.copy())
    return KalmanResult(np.array(means), np.array(covs))
