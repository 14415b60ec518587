"""Fisher information (posterior Cramér–Rao bound) and its derivatives in the controls.

The recursion of Tichavský, Muravchik & Nehorai (1998) for additive Gaussian
noise, in the information form that needs no ``Q^{-1}`` (``Q`` may be singular)::

    J[k+1] = (Q + F J[k]^{-1} F^T)^{-1} + E[ H(X[k+1])^T H(X[k+1]) ] / R
    H(X)   = (-dh/dx1, -dh/dx2, 1, 0, 0, 0)

For nonlinear dynamics ``F`` is the expectation-weighted Jacobian
``E[df/dx]`` (docs/theory.md). Inside the controller the expectations are
weighted sums over the ``N_s`` most likely particles, each propagated under the
candidate controls with *fixed* noise samples, so ``J_k`` is a deterministic,
differentiable function of the controls. The derivative is propagated forward
over the horizon with ``Phi(J) = (Q + F J^{-1} F^T)^{-1}``::

    dPhi = G dJ G^T - Phi dF G^T - G dF^T Phi,   G = Phi F J^{-1}
    dM   = E[ dH^T H + H^T dH ] / R,             dH[:2] = -hess(h) dx[:2]

(the ``dF`` terms vanish for linear dynamics). ``H`` is written for the 6-state models;
in general it is ``-grad h`` on the horizontal position, 1 on the height (and on an
altimeter bias) and 0 elsewhere, in the components the altimeter's
:class:`~sqp_tan.world.state_layout.StateLayout` names.

>>> import numpy as np
>>> from sqp_tan import DoubleIntegrator, Altimeter, DefaultTerrain, acceleration_noise_cov
>>> dyn = DoubleIntegrator(10.0, acceleration_noise_cov(10.0, 0.03))
>>> meas = Altimeter(DefaultTerrain(), R=100.0)
>>> rng = np.random.default_rng(0)
>>> x0 = np.array([0, 0, 1500, 50, 0, 0.0]) + rng.normal(size=(20, 6))
>>> w = np.full(20, 1 / 20)
>>> noise = dyn.sample_noise(rng, (5, 20))
>>> fi = fisher_information(dyn, meas, x0, w, noise, np.zeros((5, 3)),
...                         J0=np.diag(1 / np.array([300, 300, 20, 2, 2, .5]) ** 2))
>>> fi.J.shape, fi.trace.shape, fi.trace_jac.shape
((6, 6, 6), (6,), (6, 5, 3))
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, overload

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array, compact_repr, covariance
from ..errors import ParameterError, ShapeError
from ..world.state_layout import POSITION_VELOCITY_LAYOUT, measured_blocks

if TYPE_CHECKING:
    from ..world.dynamics import Dynamics
    from ..world.measurement import Altimeter
    from ..world.state_layout import StateLayout

__all__ = [
    "FisherInformation",
    "propagate_particles",
    "fisher_information",
    "fisher_hessian",
    "measurement_information",
    "linear_sensitivities",
]


def _sym(A: np.ndarray) -> np.ndarray:
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def _layout(measurement: Altimeter) -> StateLayout:
    """The state layout the altimeter reads (the 6-state one for a measurement model
    that declares none)."""
    return getattr(measurement, "layout", POSITION_VELOCITY_LAYOUT)


def _blocks(lay: StateLayout) -> tuple[Any, Any, Any, Any]:
    """``(hor, mm, mh, hm)``: the horizontal index and the
    :func:`~sqp_tan.world.state_layout.measured_blocks` of the layout."""
    return (lay.horizontal_index, *measured_blocks(lay.measured))


@overload
def propagate_particles(dynamics: Dynamics, particles: np.ndarray, noise: np.ndarray,
                        u: np.ndarray, *, sensitivities: Literal[True] = ...
                        ) -> tuple[np.ndarray, np.ndarray]: ...
@overload
def propagate_particles(dynamics: Dynamics, particles: np.ndarray, noise: np.ndarray,
                        u: np.ndarray, *, sensitivities: bool
                        ) -> tuple[np.ndarray, np.ndarray | None]: ...
def propagate_particles(dynamics: Dynamics, particles: np.ndarray, noise: np.ndarray,
                        u: np.ndarray, *, sensitivities: bool = True
                        ) -> tuple[np.ndarray, np.ndarray | None]:
    """Particle trajectories under controls ``u`` with fixed noise, and their sensitivities.

    Parameters
    ----------
    dynamics : Dynamics
        The model ``x' = f(x, u) + noise``.
    particles : array (Ns, n_x)
        States at the first step of the horizon.
    noise : array (n, Ns, n_x)
        Fixed noise samples: ``x[k+1, i] = f(x[k, i], u[k]) + noise[k, i]``.
    u : array (n, 3)
        Controls.
    sensitivities : bool
        Also return ``S[k] = dx[k] / du`` (flattened controls ``u.ravel()``).

    Returns
    -------
    X : array (n+1, Ns, n_x)
        Trajectories, ``X[0] = particles``.
    S : array or None
        ``(n+1, 6, 3n)`` for linear dynamics (the same for every particle and every
        ``u``: a shared, read-only array), else
        ``(n+1, Ns, 6, 3n)``.
    """
    n, ns = noise.shape[0], noise.shape[1]
    nu = u.shape[1]
    nx = particles.shape[-1]
    X = np.empty((n + 1, ns, nx))
    X[0] = particles
    linear = getattr(dynamics, "is_linear", False)
    if linear:
        F, B = dynamics.F, dynamics.B  # type: ignore[attr-defined]
        Bu = u @ B.T
        for k in range(n):
            X[k + 1] = X[k] @ F.T + Bu[k] + noise[k]
    else:
        for k in range(n):
            X[k + 1] = dynamics.step(X[k], u[k], noise[k])
    if not sensitivities:
        return X, None
    p = n * nu
    if linear:
        S = linear_sensitivities(F, B, n)
    else:
        S = np.zeros((n + 1, ns, nx, p))
        for k in range(n):
            A = dynamics.jac_x(X[k], u[k])
            Bk = dynamics.jac_u(X[k], u[k])
            S[k + 1] = A @ S[k]
            S[k + 1][:, :, k * nu:(k + 1) * nu] += Bk
    return X, S


def linear_sensitivities(F: np.ndarray, B: np.ndarray, n: int) -> np.ndarray:
    """``S[k] = dx[k] / du`` of linear dynamics (the same for every particle and every
    ``u``); the last few are kept, read-only, since a solve asks for the same one
    at every evaluation.

    Parameters
    ----------
    F : array (nx, nx)
    B : array (nx, nu)
    n : int
        Steps.

    Returns
    -------
    ndarray (n + 1, nx, n nu)
        Read-only.
    """
    F = np.asarray(F, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    key = (F.tobytes(), B.tobytes(), F.shape, B.shape, n)
    with _SENS_LOCK:
        S = _SENS_CACHE.get(key)
    if S is not None:
        return S
    nu = B.shape[1]
    S = np.zeros((n + 1, F.shape[0], n * nu))
    for k in range(n):
        S[k + 1] = F @ S[k]
        S[k + 1][:, k * nu:(k + 1) * nu] += B
    S.flags.writeable = False
    with _SENS_LOCK:
        _SENS_CACHE[key] = S
        while len(_SENS_CACHE) > _SENS_CACHE_SIZE:
            _SENS_CACHE.pop(next(iter(_SENS_CACHE)))
    return S


_SENS_CACHE: dict = {}
_SENS_CACHE_SIZE = 8
_SENS_LOCK = threading.Lock()


def measurement_information(measurement: Altimeter, X: np.ndarray, weights: np.ndarray,
                            order: int = 1
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``E_w[H^T H] / R`` over particle states; with ``order=2`` also the terrain Hessians.

    Parameters
    ----------
    measurement : Altimeter
        Terrain and noise variance ``R``.
    X : array (Ns, n_x)
        Particle states.
    weights : array (Ns,)
        Weights summing to one.
    order : {1, 2}
        2 also returns the terrain Hessians at the particles.

    Returns
    -------
    tuple
        ``(M (n_x, n_x), H (Ns, n_x), hess (Ns, 2, 2) or None)``.
    """
    lay = _layout(measurement)
    hor = lay.horizontal_index
    out = measurement.terrain.evaluate(X[:, hor], order=1 + (order >= 2))
    g = out[1]
    H = np.zeros((X.shape[0], lay.n_x))
    H[:, hor] = -g
    H[:, list(lay.measured[2:])] = 1.0
    M = (H.T * weights) @ H / measurement.R
    return M, H, (out[2] if order >= 2 else None)


@dataclass(frozen=True)
class FisherInformation:
    """Fisher information along a horizon and its control derivatives.

    Attributes
    ----------
    J : array (n+1, n_x, n_x)
        ``J[0] = J0`` and ``J[k]`` for k = 1..n.
    trace : array (n+1,)
        ``tr(diag(w) J[k])`` with the Fisher weights ``w``.
    dJ : array (n+1, 3n, n_x, n_x) or None
        ``dJ[k, p] = dJ[k] / du.ravel()[p]``.
    trace_jac : array (n+1, n, 3) or None
        ``d tr(diag(w) J[k]) / du``.
    X : array (n+1, Ns, n_x)
        The particle trajectories used.
    S : array or None
        Their sensitivities ``dx[k] / du`` (:func:`propagate_particles`), when the
        derivatives were computed.
    terrain_hess : array (n, Ns, 2, 2) or None
        Terrain Hessians at the particles of steps 1..n (with the derivatives).
    terrain_grad : array (n, Ns, 2) or None
        Terrain gradients at the particles of steps 1..n.
    """

    J: np.ndarray
    trace: np.ndarray
    dJ: np.ndarray | None
    trace_jac: np.ndarray | None
    X: np.ndarray
    S: np.ndarray | None = None
    terrain_hess: np.ndarray | None = None
    terrain_grad: np.ndarray | None = None

    def __repr__(self) -> str:
        return compact_repr(self)


def fisher_information(dynamics: Dynamics, measurement: Altimeter, particles: np.ndarray,
                       weights: np.ndarray, noise: np.ndarray, u: np.ndarray, J0: ArrayLike,
                       fisher_weights: ArrayLike | None = None, *,
                       derivatives: bool = True, check: bool = True) -> FisherInformation:
    """Fisher information matrices along the horizon and (optionally) their derivatives.

    Parameters
    ----------
    dynamics : Dynamics
        Model with ``Q``, ``step``, ``jac_x``, ``jac_u`` (and ``jac_x_dx``,
        ``jac_x_du`` when nonlinear).
    measurement : Altimeter
        Terrain and noise variance ``R``.
    particles : array (Ns, n_x)
        Weighted particles at the first step of the horizon.
    weights : array (Ns,)
        Non-negative weights summing to one.
    noise : array (n, Ns, n_x)
        Fixed process-noise samples.
    u : array (n, 3)
        Candidate controls.
    J0 : array (n_x, n_x)
        Information at the first step (e.g. the inverse particle covariance).
    fisher_weights : array (n_x,) or None
        Diagonal ``w`` of the weighted trace ``tr(diag(w) J)``; ``None``: 1 on the
        horizontal position, 0 elsewhere (``(1, 1, 0, 0, 0, 0)`` for the 6-state models).
    derivatives : bool
        Compute ``dJ`` and the trace Jacobian.
    check : bool
        Validate shapes (the SCP calls with ``check=False`` in its inner loop).

    Returns
    -------
    FisherInformation
    """
    lay = _layout(measurement)
    nx = lay.n_x
    if check:
        particles = as_array("particles", particles, (None, nx))
        ns = particles.shape[0]
        weights = as_array("weights", weights, (ns,))
        if np.any(weights < 0) or abs(weights.sum() - 1.0) > 1e-8:
            raise ShapeError("weights must be non-negative and sum to 1")
        noise = as_array("noise", noise, (None, ns, nx))
        u = as_array("u", u, (noise.shape[0], 3))
        J0 = covariance("J0", J0, nx, allow_singular=False)
        fisher_weights = lay.fisher_weights() if fisher_weights is None else fisher_weights
        fisher_weights = as_array("fisher_weights", fisher_weights, (nx,))
    w6 = np.asarray(lay.fisher_weights() if fisher_weights is None else fisher_weights,
                    dtype=float)
    n = noise.shape[0]
    p = 3 * n
    X, S = propagate_particles(dynamics, particles, noise, u, sensitivities=derivatives)
    linear = getattr(dynamics, "is_linear", False)
    Q = dynamics.Q
    J = np.empty((n + 1, nx, nx))
    J[0] = J0
    dJ = np.zeros((n + 1, p, nx, nx)) if derivatives else None
    # terrain at every particle of every step at once (one vectorised call)
    hor, mm, mh, hm = _blocks(lay)
    nm = len(lay.measured)
    ter = measurement.terrain.evaluate(X[1:, :, hor], order=2 if derivatives else 1)
    g = ter[1]                                    # (n, Ns, 2)
    H3 = np.empty((n, X.shape[1], nm))           # H on the measured components
    H3[..., :2] = -g
    H3[..., 2:] = 1.0
    wR = weights / measurement.R
    M = np.zeros((n, nx, nx))
    M[(slice(None),) + mm] = np.swapaxes(H3 * wR[:, None], 1, 2) @ H3
    if derivatives:
        hess = ter[2]                             # (n, Ns, 2, 2)
        # dM: dH[:, :2] = -hess @ dpos, dpos = S[k+1][:2]
        if linear:
            D = hess @ S[1:, None, hor]  # type: ignore[index]  # (n, Ns, 2, p)
        else:
            D = hess @ S[1:, :, hor]  # type: ignore[index]
        ns_ = X.shape[1]
        Hw = np.swapaxes(H3 * wR[:, None], 1, 2)  # (n, nm, Ns)
        Tm = -(Hw @ D.reshape(n, ns_, 2 * p)).reshape(n, nm, 2, p)
        Tm = np.moveaxis(Tm, 3, 1)                # (n, p, nm, 2)
        dM = np.zeros((n, p, nx, nx))
        dM[(slice(None), slice(None)) + mh] += Tm
        dM[(slice(None), slice(None)) + hm] += np.swapaxes(Tm, -1, -2)
    for k in range(n):
        if linear:
            Fb = dynamics.F  # type: ignore[attr-defined]
        else:
            A = dynamics.jac_x(X[k], u[k])
            Fb = np.einsum("i,iab->ab", weights, A)
        Jinv = np.linalg.inv(J[k])
        Phi = _sym(np.linalg.inv(Q + Fb @ Jinv @ Fb.T))
        J[k + 1] = _sym(Phi + M[k])
        if not derivatives:
            continue
        assert dJ is not None and S is not None  # allocated with the derivatives
        G = Phi @ Fb @ Jinv
        # G dJ G^T for every control direction at once (only directions p < 3k are nonzero)
        q = 3 * k
        dJ[k + 1, :q] = G @ dJ[k, :q] @ G.T
        if not linear:
            T3 = dynamics.jac_x_dx(X[k], u[k])      # (Ns, nx, nx, nx)
            Tu = dynamics.jac_x_du(X[k], u[k])      # (Ns, nx, nx, 3)
            dF = np.einsum("i,iabc,icp->pab", weights, T3, S[k])
            dF[q:q + 3] += np.einsum("i,iabc->cab", weights, Tu)
            Y = Phi @ dF @ G.T
            dJ[k + 1] -= Y + np.swapaxes(Y, -1, -2)
        dJ[k + 1] += dM[k]
    trace = np.einsum("kaa,a->k", J, w6)
    trace_jac = None
    if derivatives:
        trace_jac = np.einsum("kpaa,a->kp", dJ, w6).reshape(n + 1, n, 3)  # type: ignore[arg-type]
    return FisherInformation(J=J, trace=trace, dJ=dJ, trace_jac=trace_jac, X=X, S=S,
                             terrain_hess=ter[2] if derivatives else None,
                             terrain_grad=g)


def fisher_hessian(dynamics: Dynamics, measurement: Altimeter, weights: ArrayLike,
                   info: FisherInformation, fisher_weights: ArrayLike, beta: float,
                   dpsi: Callable[[np.ndarray], np.ndarray],
                   d2psi: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Exact Hessian (and gradient) in the controls of ``beta sum_k psi(tr(diag(w) J_k))``.

    Forward-over-reverse: the adjoint ``lambda_k = dF/dJ_k`` runs backwards,
    ``lambda_k = beta psi'(s_k) W + G_k^T lambda_{k+1} G_k`` with
    ``G_k = Phi(J_k) F J_k^{-1}``, and its directional derivatives ``d lambda_k``
    along every control at once use the forward tangents ``dJ`` of
    :func:`fisher_information` and ``dG = G dJ (J^{-1} F^T Phi F J^{-1} - J^{-1})``.
    The measurement terms need the terrain's Hessians and third derivatives
    (:meth:`~sqp_tan.world.terrain.Terrain.third_derivatives`).

    Parameters
    ----------
    dynamics : Dynamics
        Linear dynamics (``is_linear``).
    measurement : Altimeter
        Its terrain must provide third derivatives.
    weights : array (Ns,)
        Particle weights.
    info : FisherInformation
        From :func:`fisher_information` with ``derivatives=True`` at the controls.
    fisher_weights : array (6,)
        The diagonal ``w`` of the weighted trace.
    beta : float
        Weight of the Fisher term.
    dpsi, d2psi : callable
        First and second derivatives of ``psi`` (e.g. ``-1/s^2`` and ``2/s^3``).

    Returns
    -------
    H : array (3n, 3n)
        Hessian of the Fisher term in ``u.ravel()``.
    g : array (3n,)
        Its gradient (the same as the forward-mode one, up to rounding).
    """
    if not getattr(dynamics, "is_linear", False):
        raise ParameterError("fisher_hessian needs linear dynamics (is_linear = True)")
    ter = measurement.terrain
    if not getattr(ter, "has_third_derivatives", False):
        raise ParameterError(
            f"fisher_hessian needs terrain third derivatives; {type(ter).__name__} has none")
    if info.dJ is None or info.S is None:
        raise ParameterError("fisher_hessian needs fisher_information(..., derivatives=True)")
    J, dJ, X, S = info.J, info.dJ, info.X, info.S
    n = J.shape[0] - 1
    p = 3 * n
    w6 = np.asarray(fisher_weights, dtype=float)
    W = np.diag(w6)
    wR = np.asarray(weights, dtype=float) / measurement.R
    F, Q = dynamics.F, dynamics.Q  # type: ignore[attr-defined]
    s_ = info.trace
    ds = info.trace_jac.reshape(n + 1, p)  # type: ignore[union-attr]
    # forward quantities G_k, Z_k (k = 0..n-1) relating J_{k+1} to J_k
    K = np.linalg.inv(J[:n])
    Phi = np.linalg.inv(Q + F @ K @ F.T)
    Phi = _sym(Phi)
    G = Phi @ F @ K
    Z = K @ F.T @ Phi @ F @ K - K
    # terrain at every particle of steps 1..n, and the particle sums the adjoint
    # pass needs, for all steps at once (the loop below only does 6 x 6 algebra)
    lay = _layout(measurement)
    hor, mm, _, _ = _blocks(lay)
    nm = len(lay.measured)
    pos = X[1:, :, hor]
    if info.terrain_hess is not None and info.terrain_grad is not None:
        g, hess = info.terrain_grad, info.terrain_hess
    else:
        _, g, hess = ter.evaluate(pos, order=2)      # (n, Ns, 2), (n, Ns, 2, 2)
    T3 = ter.third_derivatives(pos)                    # (n, Ns, 2, 2, 2)
    P0 = np.einsum("s,ksab->kab", wR, hess)
    P1 = np.einsum("s,ksab,ksc->kabc", wR, hess, g)
    Q4 = np.einsum("s,ksab,kscd->kabcd", wR, hess, hess)
    T0 = np.einsum("s,ksadc->kadc", wR, T3)
    T1 = np.einsum("s,ksadc,kse->kadce", wR, T3, g)
    # Y[k, c] = sum_s 2 w_s/R h3_s e_sc^T with h3 = (-g, 1[, 1]), e_sc = (-hess[:, c], 0)
    Y = np.zeros((n, 2, nm, nm))
    Y[:, :, :2, :2] = 2.0 * np.einsum("s,ksa,ksbc->kcab", wR, g, hess)
    Y[:, :, 2, :2] = 2.0 * np.einsum("s,ksbc->kcb", wR, -hess)
    Y[:, :, 3:, :2] = Y[:, :, 2:3, :2]                 # an altimeter bias reads as the height
    C = S[1:, hor]                                     # (n, 2, p)
    H = np.zeros((p, p))
    grad = np.zeros(p)
    lam = beta * dpsi(s_[n]) * W
    dlam = beta * d2psi(s_[n]) * ds[n][:, None, None] * W   # (p, n_x, n_x)
    for k in range(n, 0, -1):
        i = k - 1                                      # index into the (n, ...) arrays
        Lmm = lam[mm]                                  # lambda on the measured components
        Lm = Lmm[:2, :2]
        lv = Lmm[:2, 2] if nm == 3 else Lmm[:2, 2:].sum(axis=1)
        # m(delta) = sum_s w_s/R h3^T Lambda h3: gradient and Hessian in delta_k
        dm = 2.0 * (np.einsum("bc,abc->a", Lm, P1[i]) - P0[i] @ lv)
        d2m = 2.0 * (np.einsum("bc,abcd->ad", Lm, Q4[i])
                     + np.einsum("ce,adce->ad", Lm, T1[i]) - T0[i] @ lv)
        grad += C[i].T @ dm
        H += C[i].T @ d2m @ C[i]
        # tr(dlam[a] dM_k[b]) with dM_k[b] = sum_c dM/d(delta_c) C[c, b]
        V = dlam[(slice(None),) + mm].reshape(p, nm * nm) @ Y[i].reshape(2, nm * nm).T

        H += V @ C[i]
        if k == 1:
            break
        Gk, Zk = G[k - 1], Z[k - 1]
        dG = Gk @ dJ[k - 1] @ Zk                                            # (p, n_x, n_x)
        lam_next = lam
        lam = beta * dpsi(s_[k - 1]) * W + Gk.T @ lam_next @ Gk
        dlam = (beta * d2psi(s_[k - 1]) * ds[k - 1][:, None, None] * W
                + np.swapaxes(dG, 1, 2) @ lam_next @ Gk + Gk.T @ dlam @ Gk
                + Gk.T @ lam_next @ dG)
    return 0.5 * (H + H.T), grad
