"""Compiled (numba) evaluation of the particle OCP for linear dynamics.

One call (:func:`linear_ocp_kernel`) returns the Fisher scalars, the Fisher cost,
the control and terminal terms, the gradient (one adjoint pass over ``J_k``) and
optionally the Jacobian ``ds`` of the scalars (forward tangents);
:func:`linear_ocp_hessian` returns all that and the exact Hessian of the Fisher and
terminal terms (forward over reverse, the algorithm of
:func:`sqp_tan.estimation.fisher.fisher_hessian`). They are two entry points so that a first
run that never asks for the Hessian (the default ``hessian`` model) compiles only
the first.

Under linear dynamics every particle has the same sensitivity ``C_k = dx_k[:2]/du``
(of the horizontal position; the components the altimeter reads, ``midx``, follow the
model's :class:`~sqp_tan.world.state_layout.StateLayout`),
so the particle sums are formed first: a shift ``delta`` of every particle's
position changes ``M_k = E[H^T H] / R`` by ``sum_c dM_k/d delta_c delta_c``, and
only these 2 matrices (and, for the Hessian, a few more particle sums) enter
the per-control work. The terrain stays pluggable: its heights' gradients,
Hessians (and third derivatives) at the particles are evaluated by the terrain
object and passed in as arrays.

The NumPy reference with the same interface is :mod:`sqp_tan.planning._ocp_adjoint`;
the dispatch is :mod:`sqp_tan.planning._ocp_linear`. Every routine here works on raw
float64 arrays and returns a status (0: fine, 1: a matrix that must be positive
definite was not; the caller then falls back to NumPy and its errors).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["KINDS", "linear_ocp_kernel", "linear_ocp_hessian"]

#: Fisher-cost names with a compiled scalar (``s``, ``psi`` and ``ds/dJ``)
KINDS = {"trace": 0, "inv_trace": 1, "logdet": 2}


@njit(cache=True)
def _spd_inverse(A, out):
    """``out = A^{-1}`` for symmetric positive definite ``A`` (Cholesky); returns
    ``(ok, log det A)``."""
    d = A.shape[0]
    L = np.zeros((d, d))
    logdet = 0.0
    for j in range(d):
        v = A[j, j]
        for k in range(j):
            v -= L[j, k] * L[j, k]
        if not v > 0.0:
            return False, 0.0
        L[j, j] = math.sqrt(v)
        logdet += 2.0 * math.log(L[j, j])
        for i in range(j + 1, d):
            v = A[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    Li = np.zeros((d, d))
    for j in range(d):
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, d):
            v = 0.0
            for k in range(j, i):
                v -= L[i, k] * Li[k, j]
            Li[i, j] = v / L[i, i]
    for i in range(d):
        for j in range(i, d):
            v = 0.0
            for k in range(j, d):
                v += Li[k, i] * Li[k, j]
            out[i, j] = v
            out[j, i] = v
    return True, logdet


@njit(cache=True)
def _mm(A, B, out):
    """``out = A @ B`` (small square matrices)."""
    d = A.shape[0]
    for i in range(d):
        for j in range(d):
            v = 0.0
            for k in range(d):
                v += A[i, k] * B[k, j]
            out[i, j] = v


@njit(cache=True)
def _mtm(A, B, out):
    """``out = A.T @ B``."""
    d = A.shape[0]
    for i in range(d):
        for j in range(d):
            v = 0.0
            for k in range(d):
                v += A[k, i] * B[k, j]
            out[i, j] = v


@njit(cache=True)
def _mmt(A, B, out):
    """``out = A @ B.T``."""
    d = A.shape[0]
    for i in range(d):
        for j in range(d):
            v = 0.0
            for k in range(d):
                v += A[i, k] * B[j, k]
            out[i, j] = v


@njit(cache=True)
def _particle_sums(wR, g, hess, nm):
    """Per step: ``M_k`` (nm, nm) block on the measured components and
    ``T[k, a, b, c] = -sum_s wR h3_a hess_bc``, so that ``dM_k / d delta_c = E_c + E_c^T``
    with ``E_c[midx, midx[:2]] = T[k, :, :, c]`` (``h3 = (-g, 1[, 1])``: 3 components,
    or 4 with an altimeter bias, whose row is the height's)."""
    m, ns = g.shape[0], g.shape[1]
    M3 = np.zeros((m, nm, nm))
    T = np.zeros((m, nm, 2, 2))
    h3 = np.empty(3)
    for k in range(m):
        for s in range(ns):
            h3[0] = -g[k, s, 0]
            h3[1] = -g[k, s, 1]
            h3[2] = 1.0
            w = wR[s]
            for a in range(3):
                for b in range(3):
                    M3[k, a, b] += w * h3[a] * h3[b]
                for b in range(2):
                    for c in range(2):
                        T[k, a, b, c] -= w * h3[a] * hess[k, s, b, c]
        for a in range(3, nm):        # a component read like the height (a bias)
            for b in range(3):
                M3[k, a, b] = M3[k, 2, b]
                M3[k, b, a] = M3[k, b, 2]
            for b in range(3, nm):
                M3[k, a, b] = M3[k, 2, 2]
            T[k, a] = T[k, 2]
    return M3, T


@njit(cache=True)
def _scalar(kind, J, w6, sel, sg):
    """Fisher scalar ``s(J)`` with ``psi(s)``, ``psi'(s)``, ``psi''(s)``; fills
    ``sg = ds/dJ``. Returns ``(ok, s, psi, dpsi, d2psi)``."""
    d = J.shape[0]
    sg[:, :] = 0.0
    if kind == 0:
        s = 0.0
        for a in range(d):
            s += w6[a] * J[a, a]
            sg[a, a] = w6[a]
        if not s > 0.0:
            return False, s, 0.0, 0.0, 0.0
        return True, s, 1.0 / s, -1.0 / (s * s), 2.0 / (s * s * s)
    P = np.empty((d, d))
    ok, _ = _spd_inverse(J, P)
    if not ok:
        return False, 0.0, 0.0, 0.0, 0.0
    E = np.zeros((d, d))
    if kind == 1:
        s = 0.0
        for a in range(d):
            s += w6[a] * P[a, a]
            E[a, a] = w6[a]
    else:
        q = sel.shape[0]
        Cm = np.empty((q, q))
        for a in range(q):
            for b in range(q):
                Cm[a, b] = P[sel[a], sel[b]]
        Ci = np.empty((q, q))
        ok, s = _spd_inverse(Cm, Ci)
        if not ok:
            return False, 0.0, 0.0, 0.0, 0.0
        for a in range(q):
            for b in range(q):
                E[sel[a], sel[b]] = Ci[a, b]
    tmp = np.empty((d, d))
    _mm(P, E, tmp)
    _mm(tmp, P, sg)
    for a in range(d):
        for b in range(d):
            sg[a, b] = -sg[a, b]
    return True, s, s, 1.0, 0.0


@njit(cache=True)
def _forward(F, Q, J0, M3, midx):
    """``J_k`` (k = 0..m), ``G_k = Phi_k F J_k^{-1}`` and ``Z_k = G_k^T F K_k - K_k``."""
    m, d = M3.shape[0], F.shape[0]
    J = np.zeros((m + 1, d, d))
    G = np.zeros((m, d, d))
    Z = np.zeros((m, d, d))
    J[0] = J0
    K = np.empty((d, d))
    FK = np.empty((d, d))
    A = np.empty((d, d))
    Phi = np.empty((d, d))
    for k in range(m):
        ok, _ = _spd_inverse(J[k], K)
        if not ok:
            return False, J, G, Z
        _mm(F, K, FK)
        _mmt(FK, F, A)
        for a in range(d):
            for b in range(d):
                A[a, b] += Q[a, b]
        ok, _ = _spd_inverse(A, Phi)
        if not ok:
            return False, J, G, Z
        for a in range(d):
            for b in range(d):
                J[k + 1, a, b] = Phi[a, b]
        for a in range(midx.shape[0]):
            for b in range(midx.shape[0]):
                J[k + 1, midx[a], midx[b]] += M3[k, a, b]
        _mm(Phi, FK, G[k])
        _mtm(G[k], FK, A)
        for a in range(d):
            for b in range(d):
                Z[k, a, b] = A[a, b] - K[a, b]
    return True, J, G, Z


@njit(cache=True)
def _tangents(G, T, C, midx):
    """Forward tangents ``dJ[k, p]`` (k = 0..m) of every control direction."""
    m, d, p = G.shape[0], G.shape[1], C.shape[2]
    dJ = np.zeros((m + 1, p, d, d))
    tmp = np.empty((d, d))
    for k in range(m):
        for q in range(min(3 * k, p)):
            _mm(G[k], dJ[k, q], tmp)
            _mmt(tmp, G[k], dJ[k + 1, q])
        # (a, b) outside, the directions q inside: each entry gets its terms in the
        # same order as with q outside, and the index lookups leave the inner loop
        for a in range(midx.shape[0]):
            ia = midx[a]
            for b in range(2):
                ib = midx[b]
                t0, t1 = T[k, a, b, 0], T[k, a, b, 1]
                for q in range(min(3 * (k + 1), p)):
                    v = t0 * C[k, 0, q] + t1 * C[k, 1, q]
                    dJ[k + 1, q, ia, ib] += v
                    dJ[k + 1, q, ib, ia] += v
    return dJ


@njit(cache=True)
def _adjoint_gradient(G, T, C, seeds, midx):
    """Gradient of ``sum_k beta psi(s_k)``: one backward pass
    ``lambda_k = seed_k + G_k^T lambda_{k+1} G_k`` and
    ``grad += C_k^T (2 sum_ab lambda_k[a, b] T_k[a, b, :])``."""
    m, d, p = G.shape[0], G.shape[1], C.shape[2]
    grad = np.zeros(p)
    lam = seeds[m - 1].copy()
    tmp = np.empty((d, d))
    for k in range(m, 0, -1):
        i = k - 1
        for c in range(2):
            a_c = 0.0
            for a in range(midx.shape[0]):
                for b in range(2):
                    a_c += lam[midx[a], midx[b]] * T[i, a, b, c]
            for q in range(p):
                grad[q] += 2.0 * a_c * C[i, c, q]
        if k > 1:
            _mm(lam, G[i], tmp)
            _mtm(G[i], tmp, lam)
            for a in range(d):
                for b in range(d):
                    lam[a, b] += seeds[i - 1, a, b]
    return grad


@njit(cache=True)
def _curvature_sums(wR, g, hess, T3):
    """Particle sums of the measurement Hessian (as in
    :func:`sqp_tan.estimation.fisher.fisher_hessian`):
    ``P0 (m,2,2)``, ``P1 (m,2,2,2)``, ``Q4 (m,2,2,2,2)``, ``T0 (m,2,2,2)``, ``T1 (m,2,2,2,2)``."""
    m, ns = g.shape[0], g.shape[1]
    P0 = np.zeros((m, 2, 2))
    P1 = np.zeros((m, 2, 2, 2))
    Q4 = np.zeros((m, 2, 2, 2, 2))
    T0 = np.zeros((m, 2, 2, 2))
    T1 = np.zeros((m, 2, 2, 2, 2))
    for k in range(m):
        for s in range(ns):
            w = wR[s]
            for a in range(2):
                for b in range(2):
                    P0[k, a, b] += w * hess[k, s, a, b]
                    for c in range(2):
                        P1[k, a, b, c] += w * hess[k, s, a, b] * g[k, s, c]
                        T0[k, a, b, c] += w * T3[k, s, a, b, c]
                        for e in range(2):
                            Q4[k, a, b, c, e] += w * hess[k, s, a, b] * hess[k, s, c, e]
                            T1[k, a, b, c, e] += w * T3[k, s, a, b, c] * g[k, s, e]
    return P0, P1, Q4, T0, T1


@njit(cache=True)
def _second_order(lam, sums, i, midx):
    """``d2m (2, 2)``: the Hessian in the position shift of ``tr(lambda M_k)``."""
    P0, P1, Q4, T0, T1 = sums
    d2m = np.zeros((2, 2))
    for a in range(2):
        for e in range(2):
            v = 0.0
            for b in range(2):
                for c in range(2):
                    lbc = lam[midx[b], midx[c]]
                    v += lbc * Q4[i, a, b, c, e] + lbc * T1[i, a, e, b, c]
                for j in range(2, midx.shape[0]):
                    v -= T0[i, a, e, b] * lam[midx[b], midx[j]]
            d2m[a, e] = 2.0 * v
    return d2m


@njit(cache=True)
def _dlam_step(dlam, lam, Gk, Zk, dJk, nz, b2, dsk, w6):
    """``dlam <- b2 ds W + dG^T lam G + G^T lam dG + G^T dlam G`` for every direction,
    ``dG = G dJ Z`` (zero for directions ``>= nz``)."""
    p, d = dlam.shape[0], dlam.shape[1]
    N = np.empty((d, d))
    _mm(lam, Gk, N)
    tmp = np.empty((d, d))
    tmp2 = np.empty((d, d))
    X = np.empty((d, d))
    for q in range(p):
        _mm(dlam[q], Gk, tmp)
        _mtm(Gk, tmp, dlam[q])
        if q < nz:
            _mm(Gk, dJk[q], tmp)
            _mm(tmp, Zk, tmp2)
            _mtm(tmp2, N, X)
            for a in range(d):
                for b in range(d):
                    dlam[q, a, b] += X[a, b] + X[b, a]
        for a in range(d):
            dlam[q, a, a] += b2 * dsk[q] * w6[a]


@njit(cache=True)
def _fisher_hessian(G, Z, T, C, dJ, ds, b2, seeds, w6, sums, midx):
    """Exact Hessian of ``beta sum_k 1 / tr(W J_k)`` in the first ``3m`` controls
    (forward over reverse; ``b2[k] = beta psi''(s_k)``)."""
    m, d, p = G.shape[0], G.shape[1], C.shape[2]
    H = np.zeros((p, p))
    lam = seeds[m - 1].copy()
    dlam = np.zeros((p, d, d))
    for q in range(p):
        for a in range(d):
            dlam[q, a, a] = b2[m - 1] * ds[m - 1, q] * w6[a]
    Wq = np.empty((p, 2))
    for k in range(m, 0, -1):
        i = k - 1
        d2m = _second_order(lam, sums, i, midx)
        for q in range(p):
            for c in range(2):
                v = C[i, 0, q] * d2m[0, c] + C[i, 1, q] * d2m[1, c]
                for a in range(midx.shape[0]):
                    for b in range(2):
                        v += 2.0 * dlam[q, midx[a], midx[b]] * T[i, a, b, c]
                Wq[q, c] = v
        for q in range(p):
            for r in range(p):
                H[q, r] += Wq[q, 0] * C[i, 0, r] + Wq[q, 1] * C[i, 1, r]
        if k == 1:
            break
        _dlam_step(dlam, lam, G[i], Z[i], dJ[i], 3 * i, b2[i - 1], ds[i - 1], w6)
        tmp = np.empty((d, d))
        _mm(lam, G[i], tmp)
        _mtm(G[i], tmp, lam)
        for a in range(d):
            for b in range(d):
                lam[a, b] += seeds[i - 1, a, b]
    for q in range(p):
        for r in range(q + 1, p):
            v = 0.5 * (H[q, r] + H[r, q])
            H[q, r] = v
            H[r, q] = v
    return H


@njit(cache=True)
def _quadratic_terms(u, alpha, gamma, weights, res, Sn, want_grad, want_hess):
    """Control and terminal terms: ``(control, terminal, grad (3n,), H_terminal)``."""
    p, d = u.shape[0], Sn.shape[0]
    control = 0.0
    for q in range(p):
        control += u[q] * u[q]
    rbar = np.zeros(d)
    terminal = 0.0
    for i in range(weights.shape[0]):
        for a in range(d):
            rbar[a] += weights[i] * res[i, a]
            terminal += weights[i] * res[i, a] * res[i, a]
    grad = np.zeros(p)
    if want_grad:
        for q in range(p):
            v = 2.0 * alpha * u[q]
            for a in range(d):
                v += 2.0 * gamma * Sn[a, q] * rbar[a]
            grad[q] = v
    Ht = np.zeros((p if want_hess else 0, p))
    if want_hess:
        for q in range(p):
            for r in range(q, p):
                v = 0.0
                for a in range(d):
                    v += Sn[a, q] * Sn[a, r]
                Ht[q, r] = 2.0 * gamma * v
                Ht[r, q] = Ht[q, r]
    return alpha * control, gamma * terminal, grad, Ht


@njit(cache=True)
def _first_order(F, Q, J0, w6, sel, midx, kind, beta, wR, g, hess, C, u, alpha, gamma,
                 weights, res, Sn, want_grad, want_tangents):
    """Everything but the Hessian: ``(status, s, fisher, control, terminal, grad, J, G, Z,
    T, seeds, b2, dJ, dsl)`` (``dJ``, ``dsl = ds[:, :3m]`` with ``want_tangents``)."""
    m, d, pm = g.shape[0], F.shape[0], C.shape[2]
    control, terminal, grad, _ = _quadratic_terms(u, alpha, gamma, weights, res, Sn,
                                                  want_grad, False)
    s = np.zeros(m)
    seeds = np.zeros((m, d, d))
    b2 = np.zeros(m)
    dJ = np.zeros((0, pm, d, d))
    dsl = np.zeros((0, pm))
    J = np.zeros((m + 1, d, d))
    J[0] = J0
    G = np.zeros((m, d, d))
    Z = np.zeros((m, d, d))
    T = np.zeros((m, midx.shape[0], 2, 2))
    if m == 0:
        return 0, s, 0.0, control, terminal, grad, J, G, Z, T, seeds, b2, dJ, dsl
    M3, T = _particle_sums(wR, g, hess, midx.shape[0])
    ok, J, G, Z = _forward(F, Q, J0, M3, midx)
    if not ok:
        return 1, s, 0.0, control, terminal, grad, J, G, Z, T, seeds, b2, dJ, dsl
    sg = np.zeros((m, d, d))
    value = 0.0
    for k in range(m):
        ok, s[k], psi, dpsi, d2psi = _scalar(kind, J[k + 1], w6, sel, sg[k])
        if not ok:
            return 1, s, 0.0, control, terminal, grad, J, G, Z, T, seeds, b2, dJ, dsl
        value += beta * psi
        b2[k] = beta * d2psi
        for a in range(d):
            for b in range(d):
                seeds[k, a, b] = beta * dpsi * sg[k, a, b]
    if want_grad:
        gf = _adjoint_gradient(G, T, C, seeds, midx)
        for q in range(pm):
            grad[q] += gf[q]
    if want_tangents:
        dJ = _tangents(G, T, C, midx)
        dsl = np.zeros((m, pm))
        for k in range(m):
            for q in range(pm):
                v = 0.0
                for a in range(d):
                    for b in range(d):
                        v += sg[k, a, b] * dJ[k + 1, q, a, b]
                dsl[k, q] = v
    return 0, s, value, control, terminal, grad, J, G, Z, T, seeds, b2, dJ, dsl


@njit(cache=True)
def linear_ocp_kernel(F, Q, J0, w6, sel, midx, kind, beta, wR, g, hess, C, u, alpha, gamma,
                      weights, res, Sn, want_grad, want_ds):
    """The particle OCP under linear dynamics without the Hessian, in one call.

    Parameters
    ----------
    F, Q, J0 : arrays (d, d)
        Dynamics, process noise and ``J_0 = P_l^{-1}``.
    w6 : array (d,)
        Fisher weights; ``sel`` (int64) the indices with ``w6 > 0`` (``logdet``).
    midx : int64 array (3,) or (4,)
        The state components the altimeter reads, ``horizontal, height[, bias]``
        (:attr:`~sqp_tan.world.state_layout.StateLayout.measured`; ``(0, 1, 2)`` for the
        6-state models). The state size ``d`` is that of ``F``.
    kind : int
        :data:`KINDS` code of the Fisher cost; ``beta`` its weight.
    wR : array (Ns,)
        Particle weights over ``R``.
    g, hess : arrays (m, Ns, 2), (m, Ns, 2, 2)
        Terrain gradients and Hessians at the particles of steps 1..m; ``m = 0`` skips
        the Fisher term.
    C : array (m, 2, 3m)
        Horizontal-position sensitivities ``dx_k[midx[:2]] / du`` of steps 1..m.
    u : array (3n,); alpha, gamma : floats
    weights : array (Ns,); res : array (Ns, d)
        Particle weights and terminal residuals ``x_n - target``.
    Sn : array (d, 3n)
        Terminal sensitivity.
    want_grad, want_ds : bool

    Returns
    -------
    tuple
        ``(status, s (m,), fisher, control, terminal, grad (3n,), ds (m, 3n) or (0, 3n),
        J (m+1, d, d))``
    """
    st, s, value, control, terminal, grad, J, _, _, _, _, _, _, dsl = _first_order(
        F, Q, J0, w6, sel, midx, kind, beta, wR, g, hess, C, u, alpha, gamma, weights, res,
        Sn, want_grad, want_ds)
    ds = np.zeros((dsl.shape[0], u.shape[0]))
    ds[:, :dsl.shape[1]] = dsl
    return st, s, value, control, terminal, grad, ds, J


@njit(cache=True)
def linear_ocp_hessian(F, Q, J0, w6, sel, midx, kind, beta, wR, g, hess, T3, C, u, alpha,
                       gamma, weights, res, Sn):
    """As :func:`linear_ocp_kernel` (gradient and ``ds`` always) plus the exact Hessian
    of the Fisher term (``kind`` 0, the trace) and of the terminal term; ``T3
    (m, Ns, 2, 2, 2)`` the terrain's third derivatives at the particles.

    Returns
    -------
    tuple
        ``(status, s, fisher, control, terminal, grad, ds (m, 3n), H_fisher (3n, 3n),
        H_terminal (3n, 3n), J)``
    """
    p = u.shape[0]
    st, s, value, control, terminal, grad, J, G, Z, T, seeds, b2, dJ, dsl = _first_order(
        F, Q, J0, w6, sel, midx, kind, beta, wR, g, hess, C, u, alpha, gamma, weights, res,
        Sn, True, True)
    _, _, _, Ht = _quadratic_terms(u, alpha, gamma, weights, res, Sn, False, True)
    ds = np.zeros((dsl.shape[0], p))
    ds[:, :dsl.shape[1]] = dsl
    H = np.zeros((p, p))
    if st == 0 and g.shape[0] > 0:
        pm = C.shape[2]
        sums = _curvature_sums(wR, g, hess, T3)
        H[:pm, :pm] = _fisher_hessian(G, Z, T, C, dJ, dsl, b2, seeds, w6, sums, midx)
    return st, s, value, control, terminal, grad, ds, H, Ht, J
