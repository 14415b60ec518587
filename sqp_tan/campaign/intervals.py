"""Paired bootstrap intervals of a campaign's headline numbers.

A campaign's runs are paired: run ``r`` of every policy flies the same world
(the same true initial state and noise). Its headline numbers (the
fisher/straight ratios, each policy's time-averaged RMSE and NEES) are smooth
functions of per-run arrays, so their uncertainty over the choice of worlds is
estimated by resampling runs, the same run indices for every policy at once
(:func:`scipy.stats.bootstrap` with ``paired=True``, BCa intervals, a seeded
``numpy.random.Generator``: the intervals are a deterministic function of the
run files).

The statistics are written once, vectorised over resamples: each takes per-run
arrays with the run axis last (the steps, if any, first; scipy puts its resample
axes between) and reduces over the runs, then over the steps.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> sq_f = rng.gamma(2.0, 50.0, size=(40, 11))     # squared horizontal errors, (K, T+1)
>>> sq_s = rng.gamma(2.0, 100.0, size=(40, 11))
>>> lo, hi = paired_interval(ratio_of_time_avg_rmse, (sq_f, sq_s), n_resamples=999)
>>> bool(lo < ratio_of_time_avg_rmse(sq_f.T, sq_s.T) < hi < 1.0)
True
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from ..loop.record import RunResult

#: ``statistic(*samples, axis=-1)``: a scalar per resample of the runs
Statistic = Callable[..., Any]

__all__ = [
    "CONFIDENCE_LEVEL", "N_RESAMPLES", "SEED", "METHOD",
    "paired_interval", "paired_band",
    "time_avg_rmse", "final_rmse", "ratio_of_time_avg_rmse", "ratio_of_final_rmse",
    "ratio_of_means", "pooled_mean",
    "policy_intervals", "comparison_intervals", "interval_record",
]

#: the intervals' confidence level
CONFIDENCE_LEVEL = 0.95
#: bootstrap resamples per interval
N_RESAMPLES = 9999
#: seed of the bootstrap's generator (a fixed seed: the intervals are reproducible)
SEED = 0
#: how the intervals are computed (recorded in summary.json)
METHOD = "paired bootstrap over runs (scipy.stats.bootstrap, paired=True, BCa)"


# ----------------------------------------------------------------------------- statistics
def time_avg_rmse(sq: np.ndarray, axis: int = -1) -> Any:
    """Time average of the RMSE over runs, ``mean_k sqrt(mean_r sq[k, ..., r])``.

    ``sq`` holds squared errors, steps on axis 0 and runs on ``axis`` (the last)."""
    return np.mean(np.sqrt(np.mean(sq, axis=axis)), axis=0)


def final_rmse(sq: np.ndarray, axis: int = -1) -> Any:
    """RMSE over runs at the last step, ``sqrt(mean_r sq[-1, ..., r])``."""
    return np.sqrt(np.mean(sq[-1], axis=axis))


def ratio_of_time_avg_rmse(sq_a: np.ndarray, sq_b: np.ndarray, axis: int = -1) -> Any:
    """``time_avg_rmse(a) / time_avg_rmse(b)`` (the fisher/straight ratio)."""
    return time_avg_rmse(sq_a, axis) / time_avg_rmse(sq_b, axis)


def ratio_of_final_rmse(sq_a: np.ndarray, sq_b: np.ndarray, axis: int = -1) -> Any:
    """``final_rmse(a) / final_rmse(b)``."""
    return final_rmse(sq_a, axis) / final_rmse(sq_b, axis)


def ratio_of_means(a: np.ndarray, b: np.ndarray, axis: int = -1) -> Any:
    """``mean_r a / mean_r b`` of per-run scalars (e.g. the target-miss ratio)."""
    return np.mean(a, axis=axis) / np.mean(b, axis=axis)


def pooled_mean(a: np.ndarray, axis: int = -1) -> Any:
    """Mean over runs and steps of per-run, per-step values (steps on axis 0)."""
    return np.mean(np.mean(a, axis=axis), axis=0)


# ----------------------------------------------------------------------------- intervals
def _bootstrap(statistic: Statistic, data: Sequence[np.ndarray], n_resamples: int, seed: int,
               confidence_level: float) -> Any:
    from scipy.stats import bootstrap

    kw = dict(paired=True, vectorized=True, axis=-1, method="BCa",
              n_resamples=n_resamples, confidence_level=confidence_level)
    rng = np.random.default_rng(seed)
    with warnings.catch_warnings():
        # BCa warns (and returns NaN) on a degenerate sample; reported as null below
        warnings.simplefilter("ignore")
        try:
            res = bootstrap(data, statistic, rng=rng, **kw)
        except TypeError:  # scipy < 1.15 names the generator random_state
            res = bootstrap(data, statistic, random_state=rng, **kw)
    return res.confidence_interval


def paired_interval(statistic: Statistic, samples: Sequence[ArrayLike], *,
                    n_resamples: int = N_RESAMPLES, seed: int = SEED,
                    confidence_level: float = CONFIDENCE_LEVEL) -> tuple[float, float]:
    """The paired bootstrap interval of a scalar ``statistic`` of per-run samples.

    Parameters
    ----------
    statistic : callable
        ``statistic(*samples, axis=-1)``, the runs on the last axis (vectorised:
        leading resample axes are allowed).
    samples : sequence of arrays
        Each of shape ``(K, ...)``: run ``r`` of every sample is the same world.
    n_resamples, seed, confidence_level
        The bootstrap's settings.

    Returns
    -------
    (float, float)
        The interval (NaN, NaN when it cannot be computed, e.g. fewer than 3 runs
        or identical runs).
    """
    data = tuple(np.moveaxis(np.asarray(s, dtype=np.float64), 0, -1) for s in samples)
    K = data[0].shape[-1]
    if K < 3 or any(d.shape[-1] != K for d in data):
        return float("nan"), float("nan")
    ci = _bootstrap(statistic, data, n_resamples, seed, confidence_level)
    return float(ci.low), float(ci.high)


def paired_band(samples_sq: ArrayLike, *, n_resamples: int = N_RESAMPLES, seed: int = SEED,
                confidence_level: float = CONFIDENCE_LEVEL) -> tuple[np.ndarray, np.ndarray]:
    """Per-step bootstrap band of the RMSE over runs, ``sqrt(mean_r sq[r, k])``.

    Parameters
    ----------
    samples_sq : array (K, T+1)
        Squared errors per run and step.

    Returns
    -------
    (low, high) : arrays (T+1,)
    """
    sq = np.asarray(samples_sq, dtype=np.float64)
    K, n = sq.shape
    if K < 3:
        return np.full(n, np.nan), np.full(n, np.nan)

    def stat(x: np.ndarray, axis: int = -1) -> Any:
        return np.sqrt(np.mean(x, axis=axis))                   # steps first, resamples after

    ci = _bootstrap(stat, (sq.T,), n_resamples, seed, confidence_level)
    return np.asarray(ci.low, float), np.asarray(ci.high, float)


def interval_record(lo_hi: tuple[float, float]) -> list[float] | None:
    """``[low, high]`` for summary.json (None when not finite)."""
    lo, hi = (float(v) for v in lo_hi)
    return [lo, hi] if np.isfinite(lo) and np.isfinite(hi) else None


# ----------------------------------------------------------------------------- summary blocks
def _horizontal_errors(runs: Sequence[RunResult]) -> tuple[np.ndarray, np.ndarray]:
    """The errors of the horizontal position's two components, each (K, T+1)."""
    E = np.stack([r.error for r in runs])                          # (K, T+1, n_x)
    i, j = runs[0].layout.horizontal
    return E[..., i], E[..., j]


def _sq_horizontal(runs: Sequence[RunResult]) -> np.ndarray:
    e1, e2 = _horizontal_errors(runs)
    return e1 ** 2 + e2 ** 2                                       # (K, T+1)


def policy_intervals(runs: Sequence[RunResult], pcrb_h: ArrayLike | None = None,
                     **kw: Any) -> dict[str, Any]:
    """The ``intervals`` block of one policy in summary.json.

    Parameters
    ----------
    runs : list of RunResult
    pcrb_h : array (T+1,), optional
        The policy's horizontal PCRB: the band of RMSE / PCRB is computed with the
        PCRB held at this value (its own Monte Carlo error is not included).

    Returns
    -------
    dict
        ``rmse_horizontal_time_avg``, ``rmse_horizontal_final``, ``nees_pooled_mean``
        (``[low, high]`` or None), ``rmse`` (per-step bands ``{"low", "high"}`` of
        ``x1``, ``x2`` and ``horizontal``) and ``rmse_over_pcrb_horizontal``.
    """
    e1, e2 = _horizontal_errors(runs)
    sq = e1 ** 2 + e2 ** 2
    nees = np.stack([r.nees for r in runs])                        # (K, T+1)
    bands = {c: dict(zip(("low", "high"), paired_band(e, **kw), strict=True))
             for c, e in (("x1", e1 ** 2), ("x2", e2 ** 2), ("horizontal", sq))}
    out = {
        "rmse_horizontal_time_avg": interval_record(paired_interval(time_avg_rmse, (sq,), **kw)),
        "rmse_horizontal_final": interval_record(paired_interval(final_rmse, (sq,), **kw)),
        "nees_pooled_mean": interval_record(
            paired_interval(pooled_mean, (nees,), **kw)
            if np.all(np.isfinite(nees)) else (np.nan, np.nan)),
        "rmse": bands,
    }
    if pcrb_h is not None and np.all(np.asarray(pcrb_h, dtype=float) > 0):
        # a constant scale: the BCa interval of RMSE / c is the interval of RMSE over c
        c = np.asarray(pcrb_h, dtype=float)
        h = bands["horizontal"]
        out["rmse_over_pcrb_horizontal"] = {"low": h["low"] / c, "high": h["high"] / c}
    return out


def comparison_intervals(runs_a: Sequence[RunResult], runs_b: Sequence[RunResult],
                         **kw: Any) -> dict[str, Any]:
    """The intervals of the ``a / b`` ratios over the run indices both policies flew."""
    common = sorted({r.run_index for r in runs_a} & {r.run_index for r in runs_b})
    a = [r for r in runs_a if r.run_index in common]
    b = [r for r in runs_b if r.run_index in common]
    a.sort(key=lambda r: r.run_index)
    b.sort(key=lambda r: r.run_index)
    sq_a, sq_b = _sq_horizontal(a), _sq_horizontal(b)
    miss_a = np.array([r.target_miss for r in a])
    miss_b = np.array([r.target_miss for r in b])
    return {
        "rmse_horizontal_time_avg": interval_record(
            paired_interval(ratio_of_time_avg_rmse, (sq_a, sq_b), **kw)),
        "rmse_horizontal_final": interval_record(
            paired_interval(ratio_of_final_rmse, (sq_a, sq_b), **kw)),
        "target_miss_mean": interval_record(
            paired_interval(ratio_of_means, (miss_a, miss_b), **kw)),
        "pairs": len(common),
    }
