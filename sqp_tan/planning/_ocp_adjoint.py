"""The particle OCP under linear dynamics in NumPy: particle sums first, adjoint gradient.

The readable reference of the compiled kernel (:mod:`sqp_tan.planning._ocp_kernel`, the
same algorithm and the same array interface), and the path used when numba is
missing or the Fisher cost has no compiled scalar (any registered
:class:`~sqp_tan.planning.problem.FisherCost` works here).

Under linear dynamics ``x_k^(i) = x_bar_k^(i) + C_k du`` with the same ``C_k`` for
every particle, so a control change moves every particle's position by the same
``delta_k = C_k du``. The measurement information ``M_k = sum_i w_i H_i^T H_i / R``
then changes by ``sum_c D_kc delta_kc`` with the particle sums
``D_kc = E_kc + E_kc^T``, ``E_kc[:3, :2] = T_k[:, :, c]``,
``T_k[a, b, c] = -sum_i (w_i / R) h3_i[a] hess_i[b, c]`` and ``h3 = (-grad h, 1)``.

The Fisher cost ``F = beta sum_{k=1..m} psi(s(J_k))`` with
``J_{k+1} = Phi(J_k) + M_k`` and ``dPhi = G_k dJ_k G_k^T`` (``G_k = Phi_k F J_k^{-1}``)
has the gradient of one backward pass::

    lambda_m = seed_m,  lambda_k = seed_k + G_k^T lambda_{k+1} G_k,
    seed_k = beta psi'(s_k) ds/dJ_k,
    dF/du = sum_k C_{k-1}^T a_k,  a_kc = tr(lambda_k D_{k-1,c})

instead of ``3n`` forward tangents. The Jacobian ``ds`` of the scalars (which
the Gauss-Newton and SR1 models use) still needs the tangents
``dJ_{k+1} = G_k dJ_k G_k^T + sum_c D_kc C_kc``; they are formed only on request.
"""

from __future__ import annotations

import numpy as np

from ..world.state_layout import measured_blocks

__all__ = ["particle_sums", "forward", "adjoint_gradient", "tangents", "linear_ocp_numpy"]


def particle_sums(wR: np.ndarray, g: np.ndarray, hess: np.ndarray, nm: int = 3
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``M3 (m, nm, nm)``, the block of ``M_k`` on the ``nm`` measured components, and
    ``T (m, nm, 2, 2)``."""
    m, ns = g.shape[:2]
    h3 = np.empty((m, ns, nm))
    h3[..., :2] = -g
    h3[..., 2:] = 1.0
    hw = np.swapaxes(h3 * wR[:, None], 1, 2)                            # (m, nm, Ns)
    M3 = hw @ h3
    T = -(hw @ hess.reshape(m, ns, 4)).reshape(m, nm, 2, 2)
    return M3, T


def forward(F, Q, J0, M3, midx=(0, 1, 2)):
    """``J (m+1, d, d)`` and ``G (m, d, d)`` of the information recursion."""
    m, d = M3.shape[0], F.shape[0]
    J = np.empty((m + 1, d, d))
    G = np.empty((m, d, d))
    J[0] = J0
    mm = measured_blocks(midx)[0]
    for k in range(m):
        K = np.linalg.inv(J[k])
        Phi = np.linalg.inv(Q + F @ K @ F.T)
        Phi = 0.5 * (Phi + Phi.T)
        J[k + 1] = Phi
        J[k + 1][mm] += M3[k]
        J[k + 1] = 0.5 * (J[k + 1] + J[k + 1].T)
        G[k] = Phi @ F @ K
    return J, G


def adjoint_gradient(G, T, C, seeds, midx=(0, 1, 2)):
    """Gradient of ``sum_k beta psi(s_k)`` in the first ``3m`` controls (one backward pass)."""
    m = G.shape[0]
    mh = measured_blocks(midx)[1]
    grad = np.zeros(C.shape[2])
    lam = seeds[m - 1].copy()
    for k in range(m, 0, -1):
        i = k - 1
        a = 2.0 * np.einsum("ab,abc->c", lam[mh], T[i])
        grad += C[i].T @ a
        if k > 1:
            lam = seeds[i - 1] + G[i].T @ lam @ G[i]
    return grad


def tangents(G, T, C, midx=(0, 1, 2)):
    """Forward tangents ``dJ (m+1, 3m, d, d)`` along every control direction."""
    m, d = G.shape[0], G.shape[1]
    _, mh, hm = measured_blocks(midx)
    p = C.shape[2]
    dJ = np.zeros((m + 1, p, d, d))
    for k in range(m):
        q = 3 * k
        dJ[k + 1, :q] = G[k] @ dJ[k, :q] @ G[k].T
        E = np.einsum("abc,cp->pab", T[k], C[k])          # (p, nm, 2)
        dJ[k + 1][(slice(None),) + mh] += E
        dJ[k + 1][(slice(None),) + hm] += np.swapaxes(E, 1, 2)
    return dJ


def linear_ocp_numpy(F, Q, J0, w6, fc, beta, wR, g, hess, C, u, alpha, gamma, weights,
                     res, Sn, want_grad, want_ds, midx=(0, 1, 2)):
    """The particle OCP under linear dynamics (arrays as in
    :func:`sqp_tan.planning._ocp_kernel.linear_ocp_kernel`; ``fc`` a
    :class:`~sqp_tan.planning.problem.FisherCost`).

    Returns
    -------
    tuple
        ``(s (m,), fisher, control, terminal, grad (3n,) or None, ds (m, 3n) or None,
        J (m+1, d, d), dJ or None)``
    """
    p, pm = u.shape[0], C.shape[2]
    m = g.shape[0]
    control = float(alpha * u @ u)
    terminal = float(gamma * np.einsum("i,ia,ia->", weights, res, res))
    grad = ds = dJ = None
    if want_grad:
        grad = 2.0 * alpha * u + 2.0 * gamma * Sn.T @ (weights @ res)
    if m == 0:
        J = J0[None].copy()
        return (np.zeros(0), 0.0, control, terminal, grad,
                np.zeros((0, p)) if want_ds else None, J, None)
    M3, T = particle_sums(wR, g, hess, len(midx))
    J, G = forward(F, Q, J0, M3, midx)
    s = np.asarray(fc.scalar(J[1:], w6), dtype=float)
    fisher = float(beta * np.sum(fc.psi(s)))
    if want_grad or want_ds:
        sg = np.asarray(fc.scalar_grad(J[1:], w6), dtype=float)
    if want_grad:
        seeds = beta * np.asarray(fc.dpsi(s), dtype=float)[:, None, None] * sg
        grad[:pm] += adjoint_gradient(G, T, C, seeds, midx)
    if want_ds:
        dJ = tangents(G, T, C, midx)
        ds = np.zeros((m, p))
        ds[:, :pm] = np.einsum("kab,kpab->kp", sg, dJ[1:])
    return s, fisher, control, terminal, grad, ds, J, dJ
