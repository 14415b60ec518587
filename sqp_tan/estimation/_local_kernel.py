"""Local (k-nearest-neighbour) kernel moments for the regularisation jitter (internal).

``FilterOptions(bandwidth="local")``: instead of one Gaussian kernel ``N(0, h^2 C)``
with ``C`` the cloud's *global* weighted covariance, each resampled copy of a
parent ``p`` is shrunk towards, and jittered with, the weighted mean and
covariance of the ``k`` nearest neighbours of ``p`` in horizontal position (in
the cloud before resampling, distances in units of the position block of
``C``). When the posterior has several modes, ``C`` spans the gap between
them; a neighbourhood does not, so the jitter stays inside the mode its parent came from.
"""

from __future__ import annotations

import numpy as np

__all__ = ["local_moments", "local_cov", "batched_sqrt_psd"]


def _whiten(x: np.ndarray, C: np.ndarray) -> np.ndarray:
    lam, V = np.linalg.eigh(0.5 * (C + C.T))
    keep = lam > 1e-12 * max(float(lam.max()), 0.0)
    return x @ (V[:, keep] / np.sqrt(lam[keep]))


def local_moments(x: np.ndarray, w: np.ndarray, C: np.ndarray, parents: np.ndarray,
                  k: int, hor: slice | list[int] = slice(0, 2)
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted moments of the ``k`` nearest neighbours of each parent.

    The neighbours are searched in the horizontal position ``x[:, :2]`` only, in
    units of its global covariance: the terrain's ambiguity splits the posterior
    in position, and in the full 6-D state a neighbourhood of ``k`` particles is
    no longer local (modes one global sd apart in position get mixed).

    Parameters
    ----------
    x : numpy.ndarray (N, d)
        The cloud before resampling.
    w : numpy.ndarray (N,)
        Its normalised weights.
    C : numpy.ndarray (d, d)
        Its global weighted covariance (its position block is the metric).
    parents : numpy.ndarray of int (n,)
        The resampled indices.
    k : int
        Neighbours per parent (the parent included), at most ``N``.
    hor : slice or list of int
        Index of the horizontal position in ``x`` (the model's layout; default
        ``x[:, :2]``).

    Returns
    -------
    inverse : numpy.ndarray of int (n,)
        Row of each resampled particle in the arrays below.
    nbr : numpy.ndarray of int (U, k)
        The neighbours of the ``U`` distinct parents.
    wn : numpy.ndarray (U, k)
        Their weights, normalised per row (equal when a row's weights are all 0).
    mu : numpy.ndarray (U, d)
        The local weighted means.
    """
    from scipy.spatial import cKDTree

    k = min(int(k), x.shape[0])
    uniq, inverse = np.unique(parents, return_inverse=True)
    Ch = C[hor, hor] if isinstance(hor, slice) else C[np.ix_(hor, hor)]
    y = _whiten(x[:, hor], Ch)
    _, nbr = cKDTree(y).query(y[uniq], k=k)
    nbr = np.asarray(nbr).reshape(uniq.size, k)
    wn = w[nbr]
    s = wn.sum(axis=1, keepdims=True)
    wn = np.where(s > 0, wn / np.where(s > 0, s, 1.0), 1.0 / k)
    mu = np.einsum("uk,ukd->ud", wn, x[nbr])
    return inverse, nbr, wn, mu


def local_cov(a: np.ndarray, b: np.ndarray, wn: np.ndarray, mu_a: np.ndarray,
              mu_b: np.ndarray) -> np.ndarray:
    """Local weighted cross-covariances ``(U, da, db)`` of neighbour values
    ``a (U, k, da)`` and ``b (U, k, db)``."""
    da = a - mu_a[:, None, :]
    db = b - mu_b[:, None, :]
    return np.einsum("uk,uki,ukj->uij", wn, da, db)


def batched_sqrt_psd(C: np.ndarray) -> np.ndarray:
    """``L (U, d, d)`` with ``L L^T = C`` for a stack of PSD matrices (negative
    eigenvalues clipped)."""
    lam, V = np.linalg.eigh(0.5 * (C + np.swapaxes(C, -1, -2)))
    return V * np.sqrt(np.clip(lam, 0.0, None))[:, None, :]
