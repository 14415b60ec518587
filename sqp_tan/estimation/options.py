"""The particle filters' options, the record of one update, and the kernel bandwidth.

Shared by :class:`~sqp_tan.estimation.filter.ParticleFilter` and
:class:`~sqp_tan.estimation.mpf.MarginalizedParticleFilter`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .._validation import compact_repr, number, positive_int, short
from ..errors import ParameterError
from .resampling import get_resampler

__all__ = ["FilterOptions", "UpdateInfo", "silverman_bandwidth"]


def silverman_bandwidth(n: int, d: int = 6) -> float:
    """Silverman's rule-of-thumb bandwidth ``(4 / (n (d + 2)))^(1 / (d + 4))``.

    The optimal Gaussian-kernel bandwidth (in units of the sample covariance) for
    a Gaussian density in ``d`` dimensions from ``n`` samples.

    Parameters
    ----------
    n : int
        Number of particles, >= 1.
    d : int
        Dimension, >= 1.

    Returns
    -------
    float

    Examples
    --------
    >>> round(silverman_bandwidth(10_000, 6), 4)
    0.3714
    """
    n = positive_int("n", n)
    d = positive_int("d", d)
    return (4.0 / (n * (d + 2))) ** (1.0 / (d + 4))


def _fraction(name: str, value: Any, *, low_open: bool = True,
              allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a number in (0, 1]; got {value!r}") from exc
    if allow_zero:
        ok = 0.0 <= v <= 1.0
        rng = "[0, 1]"
    else:
        ok = 0.0 < v <= 1.0
        rng = "(0, 1]"
    if not ok or not math.isfinite(v):
        raise ParameterError(f"{name} must be in {rng}; got {value!r}")
    return v


@dataclass(frozen=True)
class FilterOptions:
    """Options of :class:`~sqp_tan.estimation.filter.ParticleFilter` (immutable; checked on
    construction).

    Unknown keyword arguments raise :class:`TypeError`; out-of-range values raise
    :class:`~sqp_tan.errors.ParameterError` naming the value and the allowed range.
    """

    resampling: str = "systematic"
    """Resampling scheme, a name of :data:`sqp_tan.resampling.RESAMPLERS`."""

    ess_threshold: float = 0.5
    """Resample when the ESS after an update is below ``ess_threshold * N``, in
    ``(0, 1]``; ``1.0`` resamples at every update."""

    regularize: bool = True
    """Add Gaussian jitter ``N(0, h^2 C)`` after every resampling (regularised PF),
    ``C`` the weighted covariance of the cloud before resampling."""

    bandwidth_scale: float = 1.0
    """Factor on Silverman's bandwidth ``h``, > 0 and <= 10."""

    shrinkage: bool = True
    """Liu & West (2001) kernel shrinkage: move resampled particles towards the
    weighted mean, ``x <- a x + (1 - a) m`` with ``a = sqrt(1 - h^2)``, before the
    jitter, so that resampling plus jitter keeps the mean and covariance (ignored
    when ``h >= 1``). Without it every resampling inflates the covariance by
    ``1 + h^2`` (1.19 at ``N = 2000``) and, on the default scenario, the NEES
    falls to ~0.2 (overdispersed) after a dozen resamplings. Its price: separate
    modes of a multimodal posterior are pulled together by ``1 - a`` (10 % at
    ``N = 2000``) per resampling, which the next updates correct."""

    bandwidth: str = "global"
    """Kernel of the jitter: ``"global"`` (default), ``N(0, h^2 C)`` with ``C`` the
    cloud's weighted covariance; ``"local"``, each resampled copy of a parent is
    shrunk towards and jittered with the weighted mean and covariance of the
    parent's ``local_k`` nearest neighbours in horizontal position (in units of
    the position block of ``C``), so
    that a multimodal posterior's jitter stays inside each mode (issue 24; the
    floor is then added as ``jitter_floor^2`` times the prior variances)."""

    local_k: int = 64
    """Neighbours of the ``"local"`` kernel (the parent included), integer >= 2."""

    move: str = "jitter"
    """What follows a resampling: ``"jitter"`` (default), the regularisation above
    (when ``regularize``); ``"mh"`` (marginalised filter only), ``mh_steps``
    Metropolis-Hastings moves of each particle's position that leave the posterior
    invariant (Gilks & Berzuini 2001): a random walk with the covariance of the
    position's transition, accepted on prior-transition x likelihood given the
    particle's own past, the Kalman part recomputed. It replaces the jitter and
    the tempering (``regularize`` and ``tempering`` are then ignored)."""

    mh_steps: int = 1
    """Metropolis-Hastings moves per resampling with ``move="mh"``, integer >= 1."""

    jitter_floor: float = 0.01
    """Floor on the jitter covariance relative to the spread of the cloud before
    the update (the "prior scale"): in coordinates scaled by the prior standard
    deviations, the eigenvalues of ``C`` are raised to at least
    ``jitter_floor^2``. Keeps jitter alive when the weights degenerate onto a few
    particles; in ``[0, 1]`` (0 disables the floor)."""

    tempering: bool = True
    """Progressive correction: apply a sharp likelihood in stages (see the module
    docstring) instead of in one step. Needs the jitter of ``regularize=True``
    (without a move step between stages, staging only discards information) and
    is ignored when ``regularize`` is False."""

    tempering_ess: float = 0.1
    """Temper when the full update would leave an ESS below ``tempering_ess * N``;
    in ``(0, 1]``."""

    stage_ess: float = 0.5
    """Each tempering stage keeps this fraction of the ESS it starts with; in
    ``(0, 1)``."""

    max_stages: int = 12
    """Most tempering stages per update (the last stage applies whatever
    likelihood power remains); integer >= 1."""

    collapse_ess: float = 0.005
    """Collapse is detected when the ESS after an update is below
    ``collapse_ess * N`` (10 particles at ``N = 2000``); in ``[0, 1]``."""

    collapse_spread: float = 1e-3
    """Collapse is also detected when, in coordinates scaled by the standard
    deviations of the cloud before the update, the posterior's smallest standard
    deviation (square root of the smallest covariance eigenvalue) is below
    ``collapse_spread``; in ``[0, 1]``. One altimeter update legitimately shrinks
    the spread along the measured direction by about ``sqrt(R / var(z_pred))``
    (0.05 for 7 m noise over 120 m of predicted-height spread), so the default
    leaves a wide margin."""

    def __post_init__(self) -> None:
        if not isinstance(self.resampling, str):
            raise ParameterError(f"resampling must be a scheme name; got {short(self.resampling)}")
        get_resampler(self.resampling)  # UnknownNameError listing the valid names
        try:
            ess = number("ess_threshold", self.ess_threshold)
        except ParameterError:  # a bool, a string, ...: reported with the range below
            ess = float("nan")
        if not (0.0 < ess <= 1.0):
            raise ParameterError(
                f"ess_threshold must be in (0, 1]; got {short(self.ess_threshold)}")
        object.__setattr__(self, "ess_threshold", ess)
        for name in ("regularize", "shrinkage", "tempering"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ParameterError(
                    f"{name} must be true or false; got {short(getattr(self, name))}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        b = self.bandwidth_scale
        if not isinstance(b, (int, float, np.floating, np.integer)) or not (0 < b <= 10):
            raise ParameterError(f"bandwidth_scale must be in (0, 10]; got {b!r}")
        _fraction("jitter_floor", self.jitter_floor, allow_zero=True)
        _fraction("tempering_ess", self.tempering_ess)
        s = self.stage_ess
        if not isinstance(s, (int, float, np.floating, np.integer)) or not (0 < s < 1):
            raise ParameterError(f"stage_ess must be in (0, 1); got {s!r}")
        positive_int("max_stages", self.max_stages)
        if self.bandwidth not in ("global", "local"):
            raise ParameterError(
                f"bandwidth must be 'global' or 'local'; got {short(self.bandwidth)}")
        if self.move not in ("jitter", "mh"):
            raise ParameterError(f"move must be 'jitter' or 'mh'; got {short(self.move)}")
        positive_int("mh_steps", self.mh_steps)
        if positive_int("local_k", self.local_k) < 2:
            raise ParameterError(f"local_k must be an integer >= 2; got {self.local_k!r}")
        _fraction("collapse_ess", self.collapse_ess, allow_zero=True)
        _fraction("collapse_spread", self.collapse_spread, allow_zero=True)

    @classmethod
    def plain_sir(cls, resampling: str = "systematic") -> FilterOptions:
        """Plain SIR (bootstrap) filter: resample every step, no jitter, no tempering.

        Parameters
        ----------
        resampling : str
            Resampling scheme.

        Returns
        -------
        FilterOptions
        """
        return cls(resampling=resampling, ess_threshold=1.0, regularize=False,
                   shrinkage=False, jitter_floor=0.0, tempering=False)

    @classmethod
    def reference(cls, resampling: str = "systematic") -> FilterOptions:
        """The exact reference's options: no regularisation (no jitter, no shrinkage,
        no floor) and so no tempering; resampling at ``ess_threshold = 0.5``.

        With the marginalised filter (``estimator="mpf"``) at a large ``N`` this is
        the yardstick of the estimators (:func:`sqp_tan.loop.fixed_flight.reference_estimate`):
        every particle keeps the exact Bayes recursion of its ancestor (the sampled
        position gets the process noise of the marginal model, the altitude and
        velocity are Kalman filtered), so nothing smooths the posterior's modes
        together and the only error is Monte Carlo error, which falls as
        ``1/sqrt(N)``. The regularised default is tuned for moderate ``N``; its
        jitter uses a *global* covariance and biases a multimodal posterior, which
        more particles do not cure (issue 24). Unsuited to the plain ``"pf"``: with
        no jitter the resampled copies of a parent differ only along the three
        directions of the process noise (rank 3 of 6), and its cloud impoverishes.

        Parameters
        ----------
        resampling : str
            As for :meth:`plain_sir`, which differs only by resampling at every step.

        Returns
        -------
        FilterOptions

        Examples
        --------
        >>> o = FilterOptions.reference()
        >>> o.regularize, o.tempering, o.shrinkage, o.jitter_floor, o.ess_threshold
        (False, False, False, 0.0, 0.5)
        """
        return dataclasses.replace(cls.plain_sir(resampling), ess_threshold=0.5)

    def to_dict(self) -> dict:
        """The options as a plain dict (for run records).

        Returns
        -------
        dict
        """
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class UpdateInfo:
    """What one :meth:`~sqp_tan.estimation.filter.ParticleFilter.update` did."""

    ess_before: float
    """ESS of the weights before the update (of the predicted cloud)."""

    ess_after: float
    """ESS of the weights after the measurement update (after the last tempering
    stage), *before* any resampling: the degeneracy the update caused."""

    resampled: bool
    """Whether the cloud was resampled after the (last stage of the) update."""

    tempering_stages: int
    """Number of intermediate tempering stages (0: the likelihood was applied in
    one step); each stage was followed by a resampling."""

    collapse_detected: bool
    """Weight degeneracy or spread collapse was detected (see
    :attr:`FilterOptions.collapse_ess` and :attr:`FilterOptions.collapse_spread`)."""

    skipped: bool
    """The measurement was missing or not finite: no update was made."""

    log_evidence: float
    """Estimate of ``log p(z_k | z_0..z_{k-1})`` (product over tempering stages);
    0.0 when skipped."""

    ess_untempered: float
    """ESS the update would have left if applied in one step (equals
    ``ess_after`` when not tempered)."""

    jitter_floor_applied: bool = False
    """Whether :attr:`FilterOptions.jitter_floor` raised the jitter covariance."""

    mean: np.ndarray | None = None
    """Weighted mean of the posterior cloud *before* any final resampling and
    jitter (the paper's ``sum_i w_i x_i``); the predicted cloud's when skipped."""

    cov: np.ndarray | None = None
    """Weighted covariance of the same cloud (the estimate's covariance)."""

    def __repr__(self) -> str:
        return compact_repr(self)
