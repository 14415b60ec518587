"""Posterior Cramér-Rao bounds: the Monte Carlo PCRB and the filter-conditioned recursion.

**The bound** (Tichavský, Muravchik & Nehorai 1998) is one deterministic
recursion per policy, with expectations over the joint law of the *true* states:

.. code-block:: text

    J_0     = P0^{-1} + E[ H(X_0)^T H(X_0) ] / R
    J_{k+1} = D22 - D21 (J_k + D11)^{-1} D12,
    D11 = E[F_k^T Q^{-1} F_k],  D12 = D21^T = -E[F_k^T] Q^{-1},
    D22 = Q^{-1} + E[ H(X_{k+1})^T H(X_{k+1}) ] / R

with ``F_k = df/dx(X_k, U_k)``. For linear dynamics (``F`` constant) this is the
information form ``J_{k+1} = (Q + F J_k^{-1} F^T)^{-1} + E[H^T H] / R``, which
needs no ``Q^{-1}`` (``Q`` may be singular). Under feedback the controls are
functions of the measurements; the bound still holds here because ``F`` does not
depend on them and the measurement term is an expectation over the states the
policy actually reaches. :func:`monte_carlo_pcrb` replaces the expectations by
means over the true trajectories of a campaign's runs: this is the curve called
"PCRB" in ``summary.json`` (``pcrb_mc_std``) and the figures.

For nonlinear dynamics the general recursion is used where ``Q`` is invertible.
Where ``Q`` is singular only the information form exists, and it is evaluated
with ``F = E[F_k]``: by Jensen this understates ``D11`` and so gives a bound that
is *too high* (an approximation, flagged in the result).

**The filter-conditioned recursion** (:class:`PCRBTracker`) is the same
recursion with the expectations over one run's own filter particles after each
update. It is what the planner optimises (inside ``P_CF^l``) and a useful
per-run diagnostic, but not the bound: it is recorded per run as
``RunResult.J`` and summarised as ``pcrb_std`` ("filter-conditioned").

>>> import numpy as np
>>> from sqp_tan import DoubleIntegrator, Altimeter, acceleration_noise_cov
>>> from sqp_tan.terrain import PlanarTerrain
>>> dyn = DoubleIntegrator(10.0, acceleration_noise_cov(10.0, 0.03))
>>> meas = Altimeter(PlanarTerrain((0.1, -0.05)), R=100.0)
>>> P0 = np.diag(np.square([300.0, 300, 20, 2, 2, 0.5]))
>>> X = np.random.default_rng(0).normal(size=(3, 5, 6))    # 3 runs, T = 4
>>> J = monte_carlo_pcrb(dyn, meas, P0, X, np.zeros((3, 4, 3)))
>>> H = np.array([-0.1, 0.05, 1, 0, 0, 0])       # a plane: H is the same everywhere
>>> bool(np.allclose(J[0], np.linalg.inv(P0) + np.outer(H, H) / 100.0))
True
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array, covariance
from ..errors import ShapeError
from ..world.state_layout import state_size
from .fisher import measurement_information

if TYPE_CHECKING:
    from ..world.dynamics import Dynamics
    from ..world.measurement import Altimeter

__all__ = ["PCRBTracker", "monte_carlo_pcrb", "predict_information"]


def _sym(A: np.ndarray) -> np.ndarray:
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def _invertible(Q: np.ndarray) -> bool:
    return bool(np.linalg.cond(Q) < 1e12)


def predict_information(J: np.ndarray, Q: np.ndarray, F: np.ndarray,
                        weights: np.ndarray | None = None) -> np.ndarray:
    """The prediction step ``J_k -> J_{k+1|k}`` of the PCRB recursion.

    Parameters
    ----------
    J : array (n_x, n_x)
        Information at ``k``.
    Q : array (n_x, n_x)
        Process-noise covariance.
    F : array (n_x, n_x) or (M, n_x, n_x)
        The dynamics Jacobian, shared (linear dynamics) or one per sample.
    weights : array (M,), optional
        Weights of the samples of ``F`` (default equal), summing to 1.

    Returns
    -------
    numpy.ndarray (n_x, n_x)
        ``(Q + F J^{-1} F^T)^{-1}`` for a shared ``F``; the general
        ``Q^{-1} - Q^{-1} E[F] (J + E[F^T Q^{-1} F])^{-1} E[F]^T Q^{-1}`` for
        per-sample ``F`` with invertible ``Q``; the information form at ``E[F]``
        otherwise (too high by Jensen, see the module notes).
    """
    F = np.asarray(F, dtype=np.float64)
    if F.ndim == 3:
        w = (np.full(F.shape[0], 1.0 / F.shape[0]) if weights is None
             else np.asarray(weights, dtype=np.float64))
        Fbar = np.einsum("i,iab->ab", w, F)
        if np.allclose(F, Fbar, rtol=0, atol=1e-14 * max(1.0, np.abs(Fbar).max())):
            F = Fbar
        elif _invertible(Q):
            Qi = np.linalg.inv(Q)
            D11 = np.einsum("i,iba,bc,icd->ad", w, F, Qi, F)
            D12 = -Fbar.T @ Qi
            return _sym(Qi - D12.T @ np.linalg.solve(J + D11, D12))
        else:
            F = Fbar
    return _sym(np.linalg.inv(Q + F @ np.linalg.solve(J, F.T)))


def monte_carlo_pcrb(dynamics: Dynamics, measurement: Altimeter, P0: ArrayLike,
                     x_true: ArrayLike, u: ArrayLike,
                     measured: ArrayLike | None = None) -> np.ndarray:
    """The posterior CRB of a policy from the true trajectories of its runs.

    Parameters
    ----------
    dynamics : Dynamics
        The flight's dynamics (``Q``, ``jac_x``; ``is_linear`` and ``F`` when linear).
    measurement : Altimeter
        Terrain and noise variance ``R``.
    P0 : array (n_x, n_x)
        Prior covariance.
    x_true : array (runs, T+1, n_x)
        True states of each run.
    u : array (runs, T, 3)
        Applied controls (for the Jacobians of nonlinear dynamics).
    measured : bool array (runs, T+1), optional
        Whether a measurement was taken at ``k`` in each run (default all);
        a missing one contributes no information to that run's term.

    Returns
    -------
    numpy.ndarray (T+1, n_x, n_x)
        ``J_k``; ``sqrt(diag(J_k^{-1}))`` is the bound on each coordinate's RMSE.
    """
    nx = state_size(dynamics)
    X = as_array("x_true", x_true, (None, None, nx))
    runs, T1 = X.shape[:2]
    if runs < 1 or T1 < 1:
        raise ShapeError(f"x_true must hold at least one run and one step; got {X.shape}")
    U = as_array("u", u, (runs, T1 - 1, 3))
    m = (np.ones((runs, T1), dtype=bool) if measured is None
         else np.asarray(measured, dtype=bool))
    if m.shape != (runs, T1):
        raise ShapeError(f"measured must have shape {(runs, T1)}; got {m.shape}")
    P0 = covariance("P0", P0, nx, allow_singular=False)
    Q = np.asarray(dynamics.Q, dtype=np.float64)
    linear = bool(getattr(dynamics, "is_linear", False))

    def info(k: int) -> np.ndarray:
        M, _, _ = measurement_information(measurement, X[:, k], m[:, k] / runs)
        return M

    J = np.empty((T1, nx, nx))
    J[0] = _sym(np.linalg.inv(P0) + info(0))
    for k in range(T1 - 1):
        F = dynamics.F if linear else dynamics.jac_x(X[:, k], U[:, k])  # type: ignore[attr-defined]
        J[k + 1] = _sym(predict_information(J[k], Q, F) + info(k + 1))
    return J


class PCRBTracker:
    """The information recursion along one flight, on the filter's particles.

    ``J_0 = P0^{-1} + E[H(X_0)^T H(X_0)] / R`` (without the second term when
    ``Z_0`` was not used), then :func:`predict_information` and
    ``+ E[H^T H] / R`` with the expectations over the filter's (weighted)
    particles at ``k`` (prediction) and ``k+1`` (measurement). On a planar
    terrain with linear dynamics ``H`` is constant and ``J_k`` equals the Kalman
    filter's inverse covariance exactly. Elsewhere it is conditioned on the
    run's own filter, not the PCRB (see :func:`monte_carlo_pcrb`).

    Parameters
    ----------
    dynamics : Dynamics
    measurement : Altimeter
    P0 : array (n_x, n_x)
        Prior covariance (positive definite).
    """

    def __init__(self, dynamics: Dynamics, measurement: Altimeter, P0: ArrayLike) -> None:
        self.dynamics = dynamics
        self.measurement = measurement
        self.P0 = covariance("P0", P0, state_size(dynamics), allow_singular=False)
        self.J: np.ndarray | None = None

    def initialize(self, particles: ArrayLike, weights: ArrayLike,
                   measured: bool = True) -> np.ndarray:
        """``J_0`` from the prior and, when ``measured``, the first measurement's
        expected information."""
        J = np.linalg.inv(self.P0)
        if measured:
            M, _, _ = measurement_information(self.measurement, np.asarray(particles, float),
                                              np.asarray(weights, float))
            J = J + M
        self.J = J = _sym(J)
        return J.copy()

    def step(self, u: ArrayLike, prev_particles: ArrayLike, prev_weights: ArrayLike,
             particles: ArrayLike, weights: ArrayLike) -> np.ndarray:
        """Advance one step with control ``u``; particles at ``k`` and ``k+1``."""
        Phi = self._predict(u, prev_particles, prev_weights)
        M, _, _ = measurement_information(self.measurement, np.asarray(particles, float),
                                          np.asarray(weights, float))
        self.J = J = _sym(Phi + M)
        return J.copy()

    def skip_measurement_step(self, u: ArrayLike, prev_particles: ArrayLike,
                              prev_weights: ArrayLike) -> np.ndarray:
        """Advance without a measurement (a missing ``z``): prediction only."""
        self.J = J = self._predict(u, prev_particles, prev_weights)
        return J.copy()

    def _predict(self, u: ArrayLike, prev_particles: ArrayLike,
                 prev_weights: ArrayLike) -> np.ndarray:
        if self.J is None:
            raise RuntimeError("call initialize() before step()")
        dyn = self.dynamics
        if getattr(dyn, "is_linear", False):
            F = dyn.F  # type: ignore[attr-defined]
        else:
            F = dyn.jac_x(np.asarray(prev_particles, float), np.asarray(u, float))
        return predict_information(self.J, dyn.Q, F, np.asarray(prev_weights, float))
