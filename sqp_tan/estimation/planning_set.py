"""The planner's particle set: which ``N_s`` of the filter's ``N`` particles it optimises over.

At every receding step the controller replaces the expectations of ``P_CF^l`` by
weighted sums over ``N_s`` particles of the filter (the paper's "``N_s`` most
likely particles", section III). Two rules are registered:

``"most_likely"`` (default, the paper's rule)
    The ``N_s`` particles of largest weight, weights renormalised. **Ties** are
    broken without regard to array position: among particles of equal weight the
    ones chosen are those of smallest key ``frac(i * phi + U)`` (``phi`` the golden
    ratio, ``U`` uniform from the controller's generator, 0 without one). After a
    resampling step every weight is equal and copies of one parent sit side by
    side; ordering by position would take ``N_s`` neighbours, i.e. copies of a few
    parents. The golden-ratio keys spread the choice evenly over the array, so the
    set holds about as many distinct parents as there are groups in reach (more
    than a uniform random subset would).
``"systematic"``
    ``N_s`` indices drawn by systematic resampling from the weights, each with
    weight ``1 / N_s``: an unbiased ``N_s``-point picture of the whole posterior
    (duplicates possible where weights are large).
``"most_likely_resampled"``
    ``"most_likely"`` when every weight is equal (right after a resampling: its
    ties are then spread evenly over the cloud, an unbiased set), ``"systematic"``
    otherwise. The paper's rule is biased when the filter did not resample: its
    heaviest particles sit on the side where the recent likelihoods were largest
    (docs/theory.md, docs/results.md).

>>> import numpy as np
>>> lw = np.log(np.full(8, 1 / 8))
>>> idx = most_likely_indices(lw, 4)
>>> sorted(idx.tolist())          # spread over the array, not the first four
[0, 2, 5, 7]
>>> planning_set_names()
['most_likely', 'most_likely_resampled', 'systematic']
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from .._validation import positive_int
from ..errors import ParameterError
from ..registry import Registry

__all__ = [
    "PLANNING_SETS",
    "register_planning_set",
    "planning_set_names",
    "get_planning_set",
    "most_likely_indices",
    "planning_set",
]

_PHI = (math.sqrt(5.0) - 1.0) / 2.0  # fractional part of the golden ratio

#: Registry ``name -> rule(log_weights, ns, rng) -> (indices, weights)``.
PLANNING_SETS = Registry("planning_set")
#: ``rule(log_weights, ns, rng) -> (indices, weights)``
PlanningSetRule = Callable[[np.ndarray, int, "np.random.Generator | None"],
                           tuple[np.ndarray, np.ndarray]]


def register_planning_set(name: str) -> Callable[[PlanningSetRule], PlanningSetRule]:
    """Decorator registering a planning-set rule under ``name``.

    A rule is ``rule(log_weights (N,), ns, rng) -> (indices (ns,), weights (ns,))``
    with normalised log-weights and weights summing to 1.
    """

    return PLANNING_SETS.register(name)


def planning_set_names() -> list[str]:
    """Sorted names of the registered planning-set rules."""
    return PLANNING_SETS.names()


def get_planning_set(name: str) -> Callable:
    """The rule registered under ``name``; unknown names list the valid ones."""
    return PLANNING_SETS.get(name)


def _tie_keys(idx: np.ndarray, offset: float) -> np.ndarray:
    return np.modf(idx * _PHI + offset)[0]


def most_likely_indices(log_weights: ArrayLike, ns: int, rng: np.random.Generator | None = None
                        ) -> np.ndarray:
    """Indices of the ``ns`` largest log-weights, by decreasing weight, ties spread.

    Parameters
    ----------
    log_weights : array_like (N,)
        Log-weights (any common offset).
    ns : int
        Number of indices, ``1 <= ns <= N``.
    rng : numpy.random.Generator, optional
        Randomises the tie-breaking offset; without it the offset is 0
        (deterministic).

    Returns
    -------
    numpy.ndarray of intp (ns,)
    """
    lw = np.asarray(log_weights, dtype=np.float64)
    n = lw.size
    ns = positive_int("ns", ns)
    if ns > n:
        raise ParameterError(f"ns must be <= the number of particles {n}; got {ns}")
    offset = 0.0 if rng is None else float(rng.random())
    if ns == n:
        idx = np.arange(n)
    else:
        thr = -np.partition(-lw, ns - 1)[ns - 1]          # the ns-th largest value
        above = np.flatnonzero(lw > thr)
        tied = np.flatnonzero(lw == thr)
        need = ns - above.size
        pick = tied[np.argsort(_tie_keys(tied, offset), kind="stable")[:need]]
        idx = np.concatenate([above, pick])
    # decreasing weight; equal weights by their tie key
    order = np.lexsort((_tie_keys(idx, offset), -lw[idx]))
    return idx[order]


@register_planning_set("most_likely")
def _most_likely(log_weights: np.ndarray, ns: int, rng: np.random.Generator | None
                 ) -> tuple[np.ndarray, np.ndarray]:
    idx = most_likely_indices(log_weights, ns, rng)
    sel = np.asarray(log_weights, dtype=np.float64)[idx]
    w = np.exp(sel - sel.max())
    return idx, w / w.sum()


@register_planning_set("systematic")
def _systematic(log_weights: np.ndarray, ns: int, rng: np.random.Generator | None
                ) -> tuple[np.ndarray, np.ndarray]:
    from .resampling import systematic

    if rng is None:
        raise ParameterError("planning_set 'systematic' needs a random generator (rng)")
    lw = np.asarray(log_weights, dtype=np.float64)
    w = np.exp(lw - lw.max())
    idx = systematic(w / w.sum(), rng, positive_int("ns", ns))
    return idx, np.full(idx.size, 1.0 / idx.size)


@register_planning_set("most_likely_resampled")
def _most_likely_resampled(log_weights: np.ndarray, ns: int, rng: np.random.Generator | None
                           ) -> tuple[np.ndarray, np.ndarray]:
    lw = np.asarray(log_weights, dtype=np.float64)
    if lw.max() - lw.min() <= 1e-12:
        return _most_likely(lw, ns, rng)
    return _systematic(lw, ns, rng)


def planning_set(particles: ArrayLike, log_weights: ArrayLike, ns: int,
                 rng: np.random.Generator | None = None,
                 rule: str = "most_likely") -> tuple[np.ndarray, np.ndarray]:
    """The planner's ``ns`` particles (copies) and weights (summing to 1).

    Parameters
    ----------
    particles : array_like (N, nx)
    log_weights : array_like (N,)
    ns : int
    rng : numpy.random.Generator, optional
        The controller's generator (required by ``"systematic"``).
    rule : str
        A registered rule (:func:`planning_set_names`).

    Returns
    -------
    particles : numpy.ndarray (ns, nx)
    weights : numpy.ndarray (ns,)
    """
    idx, w = get_planning_set(rule)(log_weights, ns, rng)
    return np.array(np.asarray(particles)[idx], dtype=np.float64), np.asarray(w, np.float64)
