"""Regularised particle filter with progressive correction for terrain-aided navigation.

The filter keeps ``N`` particles ``x_i`` (shape ``(N, n_x)``, 6 for the built-in
models) and normalised
log-weights ``l_i`` (``logsumexp(l) = 0``; weights are never formed as 0/0).
One cycle is :meth:`ParticleFilter.predict` (``x <- f(x, u) + xi``,
``xi ~ N(0, Q)``) then :meth:`ParticleFilter.update` with a height
measurement:

1. log-likelihoods ``ll_i = log p(z | x_i)`` (non-finite values count as zero
   likelihood; if *every* particle has zero likelihood,
   :class:`~sqp_tan.errors.FilterCollapseError` is raised and the filter is
   left unchanged);
2. **progressive correction** (likelihood tempering, Oudjane & Musso 2000;
   Musso, Oudjane & Le Gland 2001): if the full update would leave an effective
   sample size below ``tempering_ess * N``, the likelihood is applied in stages
   ``p(z|x)^phi_1, p(z|x)^phi_2, ...`` (``sum phi_s = 1``), each ``phi_s``
   chosen by bisection so that the stage keeps ``stage_ess`` of the ESS, with
   resampling and regularisation (jitter) between stages;
3. resampling (registry :mod:`sqp_tan.resampling`) when the ESS falls below
   ``ess_threshold * N``, followed by regularisation: Gaussian jitter
   ``N(0, h^2 C)`` with ``C`` the weighted particle covariance before
   resampling (eigenvalues clipped at zero, and floored relative to the spread
   of the cloud before this update, see ``jitter_floor``) and Silverman's
   bandwidth ``h = bandwidth_scale * (4 / (N (d + 2)))^(1 / (d + 4))``.

Degeneracy ("collapse") is *detected* at every resampling (ESS below
``collapse_ess * N``, or the posterior spread fallen below ``collapse_spread``
times the spread of the cloud before the update) and counted in
:attr:`UpdateInfo.collapse_detected` and :attr:`ParticleFilter.diagnostics`; the
first detection per filter issues a :class:`~sqp_tan.errors.FilterWarning`
(later ones are only counted). Tempering is a routine part of the algorithm and
never warns.

>>> import numpy as np
>>> from sqp_tan import DoubleIntegrator, acceleration_noise_cov, Altimeter, DefaultTerrain
>>> dyn = DoubleIntegrator(10.0, acceleration_noise_cov(10.0, 0.03))
>>> meas = Altimeter(DefaultTerrain(), R=100.0)
>>> pf = ParticleFilter(dyn, meas, 1000, np.random.default_rng(1))
>>> pf.initialize([0, 0, 1500, 50, 0, 0], np.diag([300.0, 300, 20, 2, 2, 0.5]) ** 2)
>>> info = pf.update(1400.0)
>>> pf.predict(np.zeros(3))
>>> pf.particles.shape, pf.mean().shape, pf.cov().shape
((1000, 6), (6,), (6, 6))
>>> bool(info.ess_after <= info.ess_before), info.skipped
(True, False)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array, covariance
from ..errors import (
    FilterCollapseError,
    ShapeError,
)
from ..world.state_layout import state_layout, state_size
from ._local_kernel import batched_sqrt_psd, local_cov, local_moments
from ._weights import TemperingStages, WeightedCloud, floor_cov, normalized_log_weights
from ._weights import ess_of as _ess_of
from ._weights import logsumexp as _logsumexp
from ._weights import sqrt_psd as _sqrt_psd
from .options import FilterOptions, UpdateInfo, silverman_bandwidth

if TYPE_CHECKING:
    from ..world.dynamics import Dynamics
    from ..world.measurement import Altimeter

# FilterOptions, UpdateInfo and silverman_bandwidth live in .options (shared with the
# marginalised filter) and stay importable from here
__all__ = ["ParticleFilter"]


class ParticleFilter(WeightedCloud):
    """Regularised particle filter on log-weights, with progressive correction.

    Parameters
    ----------
    dynamics : Dynamics
        Model with ``step(x, u)`` on stacks ``(N, nx)``, attributes ``nx``,
        ``nu`` and the process-noise covariance ``Q`` (PSD, may be singular).
    measurement : Altimeter
        Measurement model with ``loglik(z, x)`` on stacks (shape ``(N,)``).
    n_particles : int
        Number of particles ``N`` >= 1.
    rng : numpy.random.Generator
        The only source of randomness (an int seed is accepted too).
    options : FilterOptions
        Resampling, regularisation and collapse-prevention settings.

    Attributes
    ----------
    rng : numpy.random.Generator
    options : FilterOptions
    n_particles : int
    last_info : UpdateInfo or None
        What the latest :meth:`update` did.

    Notes
    -----
    Call :meth:`initialize` (or :meth:`set_particles`) first. A measurement at
    the initial time is processed by calling :meth:`update` before the first
    :meth:`predict`.
    """

    _info_type = UpdateInfo

    def _collapse_advice(self) -> str:
        return (f"the cloud was resampled {'with' if self.options.regularize else 'without'} "
                "floored jitter; consider more particles, tempering=True or a larger "
                "jitter_floor")

    def _skipped_moments(self) -> tuple[np.ndarray, np.ndarray]:
        return self._wcov(self._x, self._w)

    def __init__(self, dynamics: Dynamics, measurement: Altimeter, n_particles: int,
                 rng: np.random.Generator | int, options: FilterOptions | None = None) -> None:
        self._init_cloud(dynamics, measurement, n_particles, rng, options, FilterOptions)
        self.nx = state_size(dynamics)
        self.nu = int(getattr(dynamics, "nu", 3))
        Q = covariance("dynamics.Q", dynamics.Q, self.nx)
        self._Lq = _sqrt_psd(Q)  # (nx, rank Q): draw only rank-many normals
        self._x: np.ndarray = None  # type: ignore[assignment]  # until initialize()
        self._lw = None  # type: ignore[assignment]
        self._w = None  # type: ignore[assignment]
        self._ess = None
        self._start_counters()

    # ------------------------------------------------------------------ state
    def initialize(self, m0: ArrayLike, P0: ArrayLike) -> None:
        """Draw ``N`` particles from ``N(m0, P0)`` with equal weights.

        Parameters
        ----------
        m0 : array_like (nx,)
            Prior mean.
        P0 : array_like (nx, nx)
            Prior covariance, symmetric positive semi-definite.

        Raises
        ------
        ShapeError
            Wrong shapes or non-finite values.
        ParameterError
            ``P0`` not symmetric positive semi-definite.
        """
        m0 = as_array("m0", m0, (self.nx,))
        P0 = covariance("P0", P0, self.nx)
        L = _sqrt_psd(P0)
        x = m0 + self.rng.standard_normal((self.n_particles, L.shape[1])) @ L.T
        self._set(x, np.full(self.n_particles, -math.log(self.n_particles)))

    def set_particles(self, particles: ArrayLike, log_weights: ArrayLike | None = None) -> None:
        """Replace the particle cloud (the arrays are copied).

        Parameters
        ----------
        particles : array_like (M, nx)
            New particles; ``M`` becomes :attr:`n_particles`.
        log_weights : array_like (M,), optional
            Log-weights up to a constant (``-inf`` allowed, not all); default equal.

        Raises
        ------
        ShapeError
            Wrong shapes or non-finite particles.
        ParameterError
            Log-weights with NaN or ``+inf``, or all ``-inf``.
        """
        x = as_array("particles", particles, (None, self.nx))
        m = x.shape[0]
        if m < 1:
            raise ShapeError("particles must hold at least one particle")
        lw = normalized_log_weights(log_weights, m)
        self.n_particles = m
        self._set(x, lw)

    def _set(self, x: np.ndarray, lw: np.ndarray, w: np.ndarray | None = None) -> None:
        self._x = x
        self._set_weights(lw, w)

    @property
    def particles(self) -> np.ndarray:
        """Particles, shape ``(N, nx)`` (a read-only view)."""
        self._require()
        v = self._x.view()
        v.flags.writeable = False
        return v

    # -------------------------------------------------------------- estimates
    def mean(self) -> np.ndarray:
        """Weighted mean of the particles, shape ``(nx,)``.

        Returns
        -------
        numpy.ndarray
        """
        self._require()
        return self._w @ self._x

    def cov(self) -> np.ndarray:
        """Weighted covariance ``sum_i w_i (x_i - m)(x_i - m)^T``, shape ``(nx, nx)``.

        Returns
        -------
        numpy.ndarray
        """
        self._require()
        return self._wcov(self._x, self._w)[1]

    @staticmethod
    def _wcov(x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = w @ x
        dT = (x - m).T
        C = (dT * w) @ dT.T
        return m, 0.5 * (C + C.T)

    def most_likely(self, ns: int, rng: np.random.Generator | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``ns`` particles of largest weight, weights renormalised to sum 1.

        Ties (equal weights, as every resampling step leaves them) are broken
        without regard to array position (see
        :func:`sqp_tan.planning_set.most_likely_indices`), so the set is not made
        of copies of a few neighbouring parents.

        Parameters
        ----------
        ns : int
            Number of particles, ``1 <= ns <= N``.
        rng : numpy.random.Generator, optional
            Randomises the tie-breaking (the controller's generator in the
            closed loop); without it ties are broken by a fixed even spread.

        Returns
        -------
        particles : numpy.ndarray (ns, nx)
            Copies, by decreasing weight.
        weights : numpy.ndarray (ns,)
            Their weights divided by their sum.

        Raises
        ------
        ParameterError
            If ``ns`` is not an integer in ``[1, N]``.
        """
        return self.planning_set(ns, rng, "most_likely")

    def planning_set(self, ns: int, rng: np.random.Generator | None = None,
                     rule: str = "most_likely") -> tuple[np.ndarray, np.ndarray]:
        """The planner's ``ns`` particles and weights under a planning-set ``rule``.

        Parameters
        ----------
        ns : int
            Number of particles, ``1 <= ns <= N``.
        rng : numpy.random.Generator, optional
            The controller's generator (required by ``"systematic"``).
        rule : str
            ``"most_likely"`` (the paper's) or ``"systematic"``, see
            :mod:`sqp_tan.planning_set`.

        Returns
        -------
        particles : numpy.ndarray (ns, nx)
        weights : numpy.ndarray (ns,)
        """
        from .planning_set import planning_set

        return planning_set(self._x, self._lw, self._check_ns(ns), rng, rule)

    # ------------------------------------------------------------- prediction
    def predict(self, u: ArrayLike) -> None:
        """Propagate the particles: ``x_i <- f(x_i, u) + xi_i``, ``xi_i ~ N(0, Q)``.

        The noise is drawn from :attr:`rng` through a precomputed square root of
        ``Q`` (only ``rank(Q)`` normals per particle; ``Q`` may be singular).

        Parameters
        ----------
        u : array_like (nu,)
            Control (acceleration) applied over the step.

        Raises
        ------
        ShapeError
            If ``u`` has the wrong shape or is not finite.
        """
        self._require()
        u = as_array("u", u, (self.nu,))
        x = np.asarray(self.dynamics.step(self._x, u), dtype=np.float64)
        if x.shape != self._x.shape:
            raise ShapeError(f"dynamics.step returned shape {x.shape}; "
                             f"expected {self._x.shape}")
        if x is self._x:
            x = x.copy()
        r = self._Lq.shape[1]
        if r:
            x += self.rng.standard_normal((x.shape[0], r)) @ self._Lq.T
        self._x = x  # weights unchanged

    # ----------------------------------------------------------------- update
    def update(self, z: float) -> UpdateInfo:
        """Weight the particles by the measurement ``z`` (and resample if needed).

        Parameters
        ----------
        z : float
            Height above ground (m). NaN or inf means "no measurement": the
            particles are left as predicted, a
            :class:`~sqp_tan.errors.MeasurementWarning` is issued and the
            returned info has ``skipped=True``.

        Returns
        -------
        UpdateInfo

        Raises
        ------
        FilterCollapseError
            If the likelihood is zero or not finite for every particle (e.g. a
            wildly wrong measurement or a cloud entirely off the map). The filter
            state is then left unchanged, so the caller may skip the measurement
            or re-initialise.
        ShapeError
            If ``z`` is not a scalar.
        """
        zf, ess0, skipped = self._read_measurement(z)
        if skipped is not None:
            return skipped

        opt = self.options
        n = self.n_particles
        x = self._x
        lw0 = self._lw  # normalised
        ll = self._loglik(zf, x)
        lw_full = lw0 + ll
        ess_full = _ess_of(lw_full)

        stages, log_ev, floor_used, remaining = 0, 0.0, False, 1.0
        prior_scale = None  # std of the cloud before the update, computed lazily
        lw = lw0
        if opt.tempering and opt.regularize and ess_full < opt.tempering_ess * n:
            prior_scale = self._prior_scale(x, self._w)
            stage = _Stages(self, zf, x, ll, prior_scale)
            lw, remaining, stages, log_ev, floor_used = stage.run(lw, n, opt)
            x, ll = stage.x, stage.ll
        lw_post = lw + remaining * ll
        s = _logsumexp(lw_post)
        log_ev += s
        lw_post = lw_post - s
        w_post = np.exp(lw_post)
        ess_after = float(1.0 / np.dot(w_post, w_post))

        collapse = False
        resample_now = self._should_resample(ess_after)
        post = self._wcov(x, w_post)   # the estimate: before resampling and jitter
        if resample_now:
            if prior_scale is None:
                prior_scale = self._prior_scale(self._x, self._w)
            collapse = self._collapsed(ess_after, post[1], prior_scale)
            x, flo = self._resample_move(x, lw_post, prior_scale, w_post, post)
            floor_used |= flo
            lw_post = np.full(n, -math.log(n))
            w_post = None

        # commit
        self._set(x, lw_post, w_post)
        return self._finish_update(ess0, ess_after, ess_full, resample_now, stages, collapse,
                                   log_ev, floor_used, post[0], post[1])

    # --------------------------------------------------------------- helpers
    def _loglik(self, z: float, x: np.ndarray) -> np.ndarray:
        ll = np.asarray(self.measurement.loglik(z, x), dtype=np.float64)
        if ll.shape != (x.shape[0],):
            raise ShapeError(f"measurement.loglik returned shape {ll.shape}; "
                             f"expected ({x.shape[0]},)")
        ok = np.isfinite(ll)
        if not ok.all():
            if not ok.any():
                raise FilterCollapseError(
                    f"the likelihood of z={z!r} is zero or not finite for all "
                    f"{x.shape[0]} particles; the filter is unchanged. Check the measurement "
                    "(outlier?) and that the cloud lies on the map, or re-initialise.")
            ll = np.where(ok, ll, -np.inf)
        return ll

    def _prior_scale(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Standard deviations of the cloud before the update, per state component."""
        m = w @ x
        d = x - m
        return np.sqrt(np.clip(w @ (d * d), 0.0, None))

    def _resample_move(self, x: np.ndarray, lw: np.ndarray, scale: np.ndarray,
                       w: np.ndarray | None = None,
                       post: tuple[np.ndarray, np.ndarray] | None = None
                       ) -> tuple[np.ndarray, bool]:
        """Resample ``x`` by the normalised ``lw``, then jitter (regularise).

        ``post`` is the weighted ``(mean, cov)`` of ``x`` if already computed.
        """
        opt = self.options
        n = x.shape[0]
        if w is None:
            w = np.exp(lw)
        w = w / w.sum()
        idx = self._resample(w, self.rng, n)
        xr = np.take(x, idx, axis=0)
        if not opt.regularize:
            return xr, False
        m, C = self._wcov(x, w) if post is None else post
        h = opt.bandwidth_scale * silverman_bandwidth(n, self.nx)
        if opt.bandwidth == "local":
            return self._local_move(x, w, C, idx, xr, h, scale), opt.jitter_floor > 0
        C, floored = self._floor_cov(C, scale)
        if opt.shrinkage and h < 1.0:
            a = math.sqrt(1.0 - h * h)
            xr = a * xr + (1.0 - a) * m
        L = _sqrt_psd(C)
        if L.shape[1]:
            xr += self.rng.standard_normal((n, L.shape[1])) @ (h * L).T
        return xr, floored

    def _local_move(self, x: np.ndarray, w: np.ndarray, C: np.ndarray, idx: np.ndarray,
                    xr: np.ndarray, h: float, scale: np.ndarray) -> np.ndarray:
        """Shrink and jitter each copy with its parent's neighbourhood moments
        (``bandwidth="local"``, :mod:`sqp_tan.estimation._local_kernel`)."""
        opt = self.options
        inv, nbr, wn, mu = local_moments(x, w, C, idx, opt.local_k,
                                         state_layout(self.dynamics).horizontal_index)
        xs = x[nbr]
        Cl = local_cov(xs, xs, wn, mu, mu)
        Cl[:, np.arange(self.nx), np.arange(self.nx)] += (opt.jitter_floor * scale) ** 2
        if opt.shrinkage and h < 1.0:
            a = math.sqrt(1.0 - h * h)
            xr = a * xr + (1.0 - a) * mu[inv]
        L = batched_sqrt_psd(Cl)
        eps = self.rng.standard_normal(xr.shape)
        return xr + h * np.einsum("nij,nj->ni", L[inv], eps)

    def _floor_cov(self, C: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, bool]:
        """Raise the eigenvalues of ``C``, scaled by ``scale``, to ``jitter_floor^2``."""
        return floor_cov(C, scale, self.options.jitter_floor)

    def __repr__(self) -> str:
        return (f"ParticleFilter(n_particles={self.n_particles}, "
                f"resampling={self.options.resampling!r})")


class _Stages(TemperingStages):
    """The particle filter's tempering stages: the likelihood ``phi * ll`` of the
    cloud ``x``, which each stage resamples and jitters."""

    def __init__(self, pf: ParticleFilter, z: float, x: np.ndarray, ll: np.ndarray,
                 prior_scale: np.ndarray) -> None:
        self.pf, self.z, self.x, self.ll, self.prior_scale = pf, z, x, ll, prior_scale

    def ess_rest(self, lw: np.ndarray, remaining: float) -> float:
        return _ess_of(lw + remaining * self.ll)

    def ess_search(self, lw: np.ndarray) -> Callable[[float], float]:
        llc = self.ll - self.ll[np.isfinite(self.ll)].max()  # shift: the weights do not change
        return lambda p: _ess_of(lw + p * llc)

    def tempered(self, lw: np.ndarray, phi: float) -> np.ndarray:
        return lw + phi * self.ll

    def move(self, phi: float, lw: np.ndarray) -> bool:
        self.x, flo = self.pf._resample_move(self.x, lw, self.prior_scale)
        self.ll = self.pf._loglik(self.z, self.x)
        return flo
