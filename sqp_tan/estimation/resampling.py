"""Resampling schemes for particle filters, and the effective sample size.

A resampling scheme draws ancestor indices ``a_1..a_M`` from normalised weights
``w`` so that the expected number of offspring of particle ``i`` is ``M w_i``
(unbiasedness); the schemes differ in the variance of the offspring counts.
Schemes are registered by name with :func:`register_resampler` and looked up
with :func:`get_resampler`; every scheme has the signature
``fn(weights, rng, n_out=None) -> indices`` (``int`` array of length ``n_out``,
default ``len(weights)``), takes an explicit :class:`numpy.random.Generator`
and never touches the global random state.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> w = np.array([0.5, 0.25, 0.25, 0.0])
>>> idx = get_resampler("systematic")(w, rng)
>>> np.bincount(idx, minlength=4)
array([2, 1, 1, 0])
>>> sorted(RESAMPLERS)
['multinomial', 'residual', 'residual_systematic', 'stratified', 'systematic']
>>> round(effective_sample_size(np.log([0.25, 0.25, 0.25, 0.25])), 12)
4.0

References
----------
Douc, Cappé & Moulines (2005), "Comparison of resampling schemes for particle
filtering"; Liu & Chen (1998), "Sequential Monte Carlo methods for dynamic
systems" (residual resampling).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_generator, positive_int
from ..errors import ParameterError
from ..registry import Registry

__all__ = [
    "RESAMPLERS",
    "register_resampler",
    "get_resampler",
    "resampler_names",
    "effective_sample_size",
    "systematic",
    "stratified",
    "multinomial",
    "residual",
    "residual_systematic",
]

Resampler = Callable[..., np.ndarray]

#: Registry ``name -> scheme`` of the resampling schemes (see :func:`register_resampler`).
RESAMPLERS = Registry("resampling scheme")

# Relative tolerance on ``sum(weights) == 1``.
_SUM_TOL = 1e-8


def register_resampler(name: str) -> Callable[[Resampler], Resampler]:
    """Decorator registering a resampling scheme under ``name``.

    Parameters
    ----------
    name : str
        Registry key, used by :func:`get_resampler` and
        :attr:`sqp_tan.filter.FilterOptions.resampling`.

    Returns
    -------
    callable
        The decorator; it returns the function unchanged.

    Examples
    --------
    >>> @register_resampler("first_only")
    ... def first_only(weights, rng, n_out=None):
    ...     return np.zeros(len(weights) if n_out is None else n_out, dtype=np.intp)
    >>> get_resampler("first_only") is first_only
    True
    >>> del RESAMPLERS["first_only"]
    """
    return RESAMPLERS.register(name)


def resampler_names() -> list[str]:
    """Sorted names of the registered resampling schemes.

    Returns
    -------
    list of str
    """
    return RESAMPLERS.names()


def get_resampler(name: str) -> Resampler:
    """The resampling scheme registered under ``name``.

    Parameters
    ----------
    name : str
        One of :func:`resampler_names`.

    Returns
    -------
    callable
        ``fn(weights, rng, n_out=None) -> indices``.

    Raises
    ------
    UnknownNameError
        If ``name`` is not registered; the message lists the valid names.
    """
    return RESAMPLERS.get(name)


def effective_sample_size(log_weights: ArrayLike) -> float:
    """Effective sample size ``1 / sum_i w_i^2`` of (unnormalised) log-weights.

    The weights are normalised first, ``w_i = exp(l_i - logsumexp(l))``, so the
    value lies in ``[1, N]``: ``N`` for equal weights, 1 when one particle holds
    all the weight. Entries of ``-inf`` (zero weight) are allowed.

    Parameters
    ----------
    log_weights : array_like (N,)
        Log-weights, up to an additive constant.

    Returns
    -------
    float

    Raises
    ------
    ParameterError
        If the array is not 1-D and non-empty, holds NaN or ``+inf``, or every
        entry is ``-inf``.
    """
    lw = np.asarray(log_weights, dtype=np.float64)
    if lw.ndim != 1 or lw.size == 0:
        raise ParameterError(f"log_weights must be a non-empty 1-D array; got shape {lw.shape}")
    if np.isnan(lw).any() or np.isposinf(lw).any():
        raise ParameterError("log_weights must not contain NaN or +inf")
    m = lw.max()
    if not np.isfinite(m):
        raise ParameterError("every log-weight is -inf: there is no weight to normalise")
    w = np.exp(lw - m)
    s = w.sum()
    return float(s * s / np.dot(w, w))


def _prepare(weights: ArrayLike, rng: np.random.Generator | int, n_out: int | None
             ) -> tuple[np.ndarray, np.random.Generator, int]:
    """Check normalised weights, the generator and ``n_out``."""
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or w.size == 0:
        raise ParameterError(f"weights must be a non-empty 1-D array; got shape {w.shape}")
    if not np.isfinite(w).all():
        raise ParameterError("weights must be finite (no NaN or inf)")
    if w.min() < 0:
        raise ParameterError(f"weights must be >= 0; the smallest is {w.min():.3g}")
    total = w.sum()
    if abs(total - 1.0) > _SUM_TOL:
        raise ParameterError(
            f"weights must sum to 1 (within {_SUM_TOL:g}); they sum to {total!r}. "
            "Normalise them first, e.g. from log-weights with logsumexp.")
    n = w.size if n_out is None else positive_int("n_out", n_out)
    return w, as_generator(rng), n


def _search(w: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Indices ``i`` with ``cumsum(w)[i-1] <= u < cumsum(w)[i]`` (sorted or not ``u``)."""
    c = np.cumsum(w)
    c[-1] = np.inf  # rounding: the last cumulative weight may fall short of 1
    return np.searchsorted(c, u, side="right")


@register_resampler("systematic")
def systematic(weights: ArrayLike, rng: np.random.Generator | int,
               n_out: int | None = None) -> np.ndarray:
    """Systematic resampling: one uniform, ``u_j = (U + j) / M``.

    Parameters
    ----------
    weights : array_like (N,)
        Normalised weights (>= 0, summing to 1).
    rng : numpy.random.Generator
        Source of randomness.
    n_out : int, optional
        Number ``M`` of indices to draw (default ``N``).

    Returns
    -------
    numpy.ndarray of intp (M,)
        Ancestor indices, in increasing order. Particle ``i`` gets
        ``floor(M w_i)`` or ``ceil(M w_i)`` offspring.
    """
    w, rng, n = _prepare(weights, rng, n_out)
    u = (rng.random() + np.arange(n)) / n
    return _search(w, u)


@register_resampler("stratified")
def stratified(weights: ArrayLike, rng: np.random.Generator | int,
               n_out: int | None = None) -> np.ndarray:
    """Stratified resampling: one uniform per stratum, ``u_j = (U_j + j) / M``.

    Parameters
    ----------
    weights : array_like (N,)
        Normalised weights (>= 0, summing to 1).
    rng : numpy.random.Generator
        Source of randomness.
    n_out : int, optional
        Number ``M`` of indices to draw (default ``N``).

    Returns
    -------
    numpy.ndarray of intp (M,)
        Ancestor indices, in increasing order.
    """
    w, rng, n = _prepare(weights, rng, n_out)
    u = (rng.random(n) + np.arange(n)) / n
    return _search(w, u)


@register_resampler("multinomial")
def multinomial(weights: ArrayLike, rng: np.random.Generator | int,
                n_out: int | None = None) -> np.ndarray:
    """Multinomial resampling: ``M`` independent draws from ``w``.

    Parameters
    ----------
    weights : array_like (N,)
        Normalised weights (>= 0, summing to 1).
    rng : numpy.random.Generator
        Source of randomness.
    n_out : int, optional
        Number ``M`` of indices to draw (default ``N``).

    Returns
    -------
    numpy.ndarray of intp (M,)
        Ancestor indices (in the order drawn).
    """
    w, rng, n = _prepare(weights, rng, n_out)
    return _search(w, rng.random(n))


def _residual(weights: ArrayLike, rng: np.random.Generator | int, n_out: int | None,
              remainder: Resampler) -> np.ndarray:
    w, rng, n = _prepare(weights, rng, n_out)
    nw = n * w
    counts = np.floor(nw).astype(np.intp)
    det = np.repeat(np.arange(w.size), counts)
    r = n - det.size
    if r == 0:
        return det
    res = nw - counts
    res /= res.sum()
    return np.concatenate([det, remainder(res, rng, r)])


@register_resampler("residual")
def residual(weights: ArrayLike, rng: np.random.Generator | int,
             n_out: int | None = None) -> np.ndarray:
    """Residual resampling with a **multinomial** remainder (Liu & Chen 1998).

    Particle ``i`` first gets ``floor(M w_i)`` offspring deterministically; the
    remaining ``R = M - sum_i floor(M w_i)`` indices are drawn multinomially from
    the residual weights ``(M w_i - floor(M w_i)) / R``. Use
    ``"residual_systematic"`` for a systematic remainder.

    Parameters
    ----------
    weights : array_like (N,)
        Normalised weights (>= 0, summing to 1).
    rng : numpy.random.Generator
        Source of randomness.
    n_out : int, optional
        Number ``M`` of indices to draw (default ``N``).

    Returns
    -------
    numpy.ndarray of intp (M,)
        The deterministic indices (increasing) followed by the remainder.
    """
    return _residual(weights, rng, n_out, multinomial)


@register_resampler("residual_systematic")
def residual_systematic(weights: ArrayLike, rng: np.random.Generator | int,
                        n_out: int | None = None) -> np.ndarray:
    """Residual resampling whose remainder is drawn by systematic resampling.

    As :func:`residual`, but the ``R`` remaining indices come from
    :func:`systematic` on the residual weights (lower variance, still unbiased).

    Parameters
    ----------
    weights : array_like (N,)
        Normalised weights (>= 0, summing to 1).
    rng : numpy.random.Generator
        Source of randomness.
    n_out : int, optional
        Number ``M`` of indices to draw (default ``N``).

    Returns
    -------
    numpy.ndarray of intp (M,)
        The deterministic indices (increasing) followed by the remainder.
    """
    return _residual(weights, rng, n_out, systematic)
