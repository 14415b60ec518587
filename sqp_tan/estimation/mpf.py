"""Marginalised (Rao-Blackwellised) particle filter for terrain-aided navigation.

After Schön, Gustafsson & Nordlund, "Marginalized particle filters for mixed
linear/nonlinear state-space models", IEEE Trans. Signal Processing 53(7), 2005
(below "SGN05"), whose example is terrain-aided navigation.

The state is split into the *nonlinear* part ``xn = (x1, x2)`` (horizontal
position, sampled: ``N`` particles ``xn_i``) and the *linear* part
``xl = (x3, v1, v2, v3)``, carried for every particle by a Kalman filter
``xl | xn_{0:k}^i, z_{0:k} ~ N(m_i, P)``. With the linear double integrator
``x' = F x + B u + xi`` and the altimeter ``z = x3 - h_map(x1, x2) + eta`` the
model has the mixed linear/nonlinear form of SGN05, eq. (1):

* ``xn' = fn(xn) + An xl + wn``, ``fn(xn) = Fnn xn + Bn u``, ``An = Fnl``;
* ``xl' = fl(xn) + Al xl + wl``, ``fl(xn) = Fln xn + Bl u``, ``Al = Fll``;
* ``z = h(xn) + C xl + eta``, ``h(xn) = -h_map(xn)``, ``C = (1, 0, 0, 0)``;

with ``(wn, wl) ~ N(0, Q)``, ``Q`` partitioned into ``Qn, Qnl, Ql`` (the noise of
the two parts is correlated; the default ``Q`` is even singular). Because ``An``,
``C``, ``Q`` and ``R`` do not depend on the particle, the Riccati recursion of
``P`` is the same for every particle: one ``4 x 4`` recursion per step and an
``(N, 4)`` array of conditional means.

One cycle (SGN05, Algorithm 1, with the correlated-noise form of its section
II-B):

1. **measurement update** (:meth:`MarginalizedParticleFilter.update`): weights
   ``w_i *= N(z; h(xn_i) + C m_i, C P C^T + R)`` (log-weights), Kalman update of
   every ``m_i`` and of the shared ``P``; then resampling of the pairs
   ``(xn_i, m_i)`` when the ESS falls below ``ess_threshold * N``;
2. **time update** (:meth:`MarginalizedParticleFilter.predict`): sample
   ``xn_i' ~ N(fn(xn_i) + An m_i, An P An^T + Qn)`` (the bootstrap proposal of
   the marginal model: the weights do not change), then use the sampled
   transition ``zeta_i = xn_i' - fn(xn_i) = An xl + wn`` as a second measurement
   of the linear part (SGN05 eq. (24)): condition ``xl`` on ``zeta_i``, and
   propagate it with the decorrelated dynamics ``xl' = (Al - D An) xl + fl(xn)
   + D zeta + w``, ``D = Qln Qn^+``, ``w ~ N(0, Ql - D Qnl)``.

The guards of :class:`~sqp_tan.filter.ParticleFilter` are kept, with the same
:class:`~sqp_tan.filter.FilterOptions`:

* a non-finite measurement is skipped (prediction only) with a
  :class:`~sqp_tan.errors.MeasurementWarning`;
* if the likelihood is zero or not finite for every particle,
  :class:`~sqp_tan.errors.FilterCollapseError` is raised and the filter is left
  unchanged;
* **progressive correction**: the likelihood of the linear-Gaussian part raised
  to a power ``phi`` is a Gaussian likelihood with variance ``R / phi`` (times
  a constant), so staged updates with ``R / phi_s``, ``sum phi_s = 1``, apply
  exactly the information of one update; each ``phi_s`` is chosen by bisection
  to keep ``stage_ess`` of the ESS, with resampling and regularisation between
  stages;
* **regularisation** of the sampled part after every resampling: Liu & West
  shrinkage and Gaussian jitter ``delta ~ N(0, h^2 C_n)`` of ``xn`` (``C_n``
  the weighted covariance of ``xn``, floored by ``jitter_floor``; Silverman's
  bandwidth in ``d = 2`` dimensions), and the conditional means moved along
  with it by their regression on ``xn``, ``m_i += G (xn_i^new - xn_i)``,
  ``G = C_mn C_n^{-1}``: the weighted mean and covariance of the pairs
  ``(xn_i, m_i)`` are then kept exactly (in expectation), cross terms included;
* collapse detection (ESS below ``collapse_ess * N`` or the posterior spread of
  the full 6-D covariance below ``collapse_spread`` of the spread before the
  update), counted, with one :class:`~sqp_tan.errors.FilterWarning`.

Dynamics that are not linear (``is_linear`` false, e.g.
:class:`~sqp_tan.dynamics.DragDoubleIntegrator`, or a model whose ``step`` does
not match its ``F`` and ``B``) are refused with a
:class:`~sqp_tan.errors.ParameterError`: the marginalisation would be wrong.

The state estimate is the mixture moments: ``mean = sum_i w_i (xn_i, m_i)``;
``cov`` = the weighted covariance of the pairs ``(xn_i, m_i)`` plus ``P`` in the
linear block. :attr:`MarginalizedParticleFilter.particles` are the pairs
``(xn_i, m_i)`` (6-D); :meth:`MarginalizedParticleFilter.planning_set` draws the
linear part from each particle's conditional Gaussian.

>>> import numpy as np
>>> from sqp_tan import DoubleIntegrator, acceleration_noise_cov, Altimeter, DefaultTerrain
>>> dyn = DoubleIntegrator(10.0, acceleration_noise_cov(10.0, 0.03))
>>> meas = Altimeter(DefaultTerrain(), R=100.0)
>>> f = MarginalizedParticleFilter(dyn, meas, 1000, np.random.default_rng(1))
>>> f.initialize([0, 0, 1500, 50, 0, 0], np.diag([300.0, 300, 20, 2, 2, 0.5]) ** 2)
>>> info = f.update(1400.0)
>>> f.predict(np.zeros(3))
>>> f.particles.shape, f.mean().shape, f.cov().shape, f.linear_cov.shape
((1000, 6), (6,), (6, 6), (4, 4))
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array, as_generator, covariance
from ..errors import (
    FilterCollapseError,
    ParameterError,
    ShapeError,
)
from ..world.dynamics import Dynamics
from ..world.measurement import Altimeter
from ._mpf_parts import MPFStages, check_linear, local_move, mh_resample_move, pinv_psd
from ._weights import WeightedCloud, floor_cov, normalized_log_weights
from ._weights import ess_of as _ess_of
from ._weights import logsumexp as _logsumexp
from ._weights import sqrt_psd as _sqrt_psd
from .options import FilterOptions, UpdateInfo, silverman_bandwidth

__all__ = ["MarginalizedParticleFilter", "NONLINEAR", "LINEAR"]

#: state indices of the sampled (nonlinear) part: horizontal position
NONLINEAR = (0, 1)
#: state indices of the Kalman (linear) part: altitude and velocity
LINEAR = (2, 3, 4, 5)

_N = list(NONLINEAR)
_L = list(LINEAR)
_LOG2PI = math.log(2.0 * math.pi)


class MarginalizedParticleFilter(WeightedCloud):
    """Marginalised particle filter: ``(x1, x2)`` sampled, ``(x3, v)`` by Kalman filters.

    Parameters
    ----------
    dynamics : Dynamics
        Linear model ``x' = F x + B u + xi`` (``is_linear`` true, attributes
        ``F``, ``B``, ``Q``), e.g. :class:`~sqp_tan.dynamics.DoubleIntegrator`.
        Anything else raises :class:`~sqp_tan.errors.ParameterError`.
    measurement : Altimeter
        Height above ground ``z = x3 - h_map(x1, x2) + eta``.
    n_particles : int
        Number of particles ``N`` >= 1.
    rng : numpy.random.Generator
        The only source of randomness (an int seed is accepted too).
    options : FilterOptions
        Resampling, regularisation, tempering and collapse settings (see the
        module docstring for what they mean here).

    Attributes
    ----------
    rng : numpy.random.Generator
    options : FilterOptions
    n_particles : int
    last_info : UpdateInfo or None
        What the latest :meth:`update` did.
    """

    _info_type = UpdateInfo

    nx = 6
    nu = 3
    _label = "marginalised particle filter"

    def extra_diagnostics(self) -> dict:
        """The linear part's record: ``linear_std`` (the standard deviations of
        ``(x3, v1, v2, v3)`` from the shared Riccati covariance ``P``, one 4 x 4
        recursion for every particle) and ``linear_cov`` (``P`` itself), now.

        Returns
        -------
        dict
        """
        if self._P is None:
            return {"riccati": "one shared 4 x 4 recursion", "linear_std": None,
                    "linear_cov": None}
        return {"riccati": "one shared 4 x 4 recursion",
                "linear_std": np.sqrt(np.clip(np.diag(self._P), 0.0, None)).tolist(),
                "linear_cov": self._P.tolist()}

    def __init__(self, dynamics: Dynamics, measurement: Altimeter, n_particles: int,
                 rng: np.random.Generator | int, options: FilterOptions | None = None) -> None:
        F, B = check_linear(dynamics)
        if not isinstance(measurement, Altimeter):
            raise ParameterError(
                "the marginalised particle filter needs the altimeter model "
                f"z = x3 - h_map(x1, x2) + eta (sqp_tan.Altimeter); got "
                f"{type(measurement).__name__}")
        self._init_cloud(dynamics, measurement, n_particles, rng, options, FilterOptions)
        Q = covariance("dynamics.Q", dynamics.Q, 6)
        self._Fnn, self._An = F[np.ix_(_N, _N)], F[np.ix_(_N, _L)]
        self._Fln, self._Al = F[np.ix_(_L, _N)], F[np.ix_(_L, _L)]
        self._Bn, self._Bl = B[_N], B[_L]
        self._Fnn_eye = bool(np.array_equal(self._Fnn, np.eye(2)))
        Qn, Qnl, Ql = Q[np.ix_(_N, _N)], Q[np.ix_(_N, _L)], Q[np.ix_(_L, _L)]
        self._Qn = Qn
        D = Qnl.T @ pinv_psd(Qn)                    # Qln Qn^+ (4, 2)
        self._D = D
        self._Abar = self._Al - D @ self._An
        Qbar = Ql - D @ Qnl
        self._Qbar = 0.5 * (Qbar + Qbar.T)
        self._R = float(measurement.R)
        self._xn: np.ndarray = None  # type: ignore[assignment]  # until initialize()
        self._cov: np.ndarray | None = None
        self._ml: np.ndarray = None  # type: ignore[assignment]
        self._P: np.ndarray = None  # type: ignore[assignment]
        self._lw = self._w = None  # type: ignore[assignment]
        self._ess = None
        self._start_counters()

    # ------------------------------------------------------------------ state
    def initialize(self, m0: ArrayLike, P0: ArrayLike) -> None:
        """Draw ``xn_i ~ N(m0_n, P0_nn)``; set ``m_i``, ``P`` to the conditional prior.

        ``m_i = m0_l + P0_ln P0_nn^+ (xn_i - m0_n)``, ``P = P0_ll - P0_ln P0_nn^+ P0_nl``;
        equal weights.

        Parameters
        ----------
        m0 : array_like (6,)
            Prior mean.
        P0 : array_like (6, 6)
            Prior covariance, symmetric positive semi-definite.

        Raises
        ------
        ShapeError
            Wrong shapes or non-finite values.
        ParameterError
            ``P0`` not symmetric positive semi-definite.
        """
        m0 = as_array("m0", m0, (6,))
        P0 = covariance("P0", P0, 6)
        Pnn = P0[np.ix_(_N, _N)]
        G = P0[np.ix_(_L, _N)] @ pinv_psd(Pnn)
        L = _sqrt_psd(Pnn)
        n = self.n_particles
        xn = m0[_N] + self.rng.standard_normal((n, L.shape[1])) @ L.T
        ml = m0[_L] + (xn - m0[_N]) @ G.T
        P = P0[np.ix_(_L, _L)] - G @ P0[np.ix_(_N, _L)]
        self._set(xn, ml, 0.5 * (P + P.T), np.full(n, -math.log(n)))

    def set_particles(self, particles: ArrayLike, log_weights: ArrayLike | None = None,
                      linear_cov: ArrayLike | None = None) -> None:
        """Replace the cloud: ``particles[:, :2]`` are ``xn_i``, ``particles[:, 2:]`` the ``m_i``.

        Parameters
        ----------
        particles : array_like (M, 6)
            New pairs ``(xn_i, m_i)``; ``M`` becomes :attr:`n_particles`.
        log_weights : array_like (M,), optional
            Log-weights up to a constant (``-inf`` allowed, not all); default equal.
        linear_cov : array_like (4, 4), optional
            The shared conditional covariance ``P``; default the current one
            (zero if the filter was never initialised).

        Raises
        ------
        ShapeError
            Wrong shapes or non-finite values.
        ParameterError
            Log-weights with NaN or ``+inf``, or all ``-inf``; ``linear_cov`` not PSD.
        """
        x = as_array("particles", particles, (None, 6))
        m = x.shape[0]
        if m < 1:
            raise ShapeError("particles must hold at least one particle")
        lw = normalized_log_weights(log_weights, m)
        if linear_cov is not None:
            P = covariance("linear_cov", linear_cov, 4)
        elif self._P is not None:
            P = self._P.copy()
        else:
            P = np.zeros((4, 4))
        self.n_particles = m
        self._set(x[:, _N].copy(), x[:, _L].copy(), P, lw)

    def _set(self, xn, ml, P, lw, w=None, past=None) -> None:
        self._xn, self._ml, self._P = xn, ml, P
        self._past = past  # the MH move's record of the particles' past (predict)
        self._set_weights(lw, w)
        self._cov = None  # mixture covariance, computed on demand

    @property
    def particles(self) -> np.ndarray:
        """The pairs ``(xn_i, m_i)``, shape ``(N, 6)`` (a new read-only array)."""
        self._require()
        x = np.empty((self._xn.shape[0], 6))
        x[:, _N] = self._xn
        x[:, _L] = self._ml
        x.flags.writeable = False
        return x

    @property
    def linear_cov(self) -> np.ndarray:
        """The shared conditional covariance ``P`` of ``(x3, v1, v2, v3)``, (4, 4), a copy."""
        self._require()
        return self._P.copy()

    # -------------------------------------------------------------- estimates
    def _moments(self, xn, ml, P, w) -> tuple[np.ndarray, np.ndarray]:
        x = np.empty((xn.shape[0], 6))
        x[:, _N] = xn
        x[:, _L] = ml
        m = w @ x
        dT = (x - m).T
        C = (dT * w) @ dT.T
        C[np.ix_(_L, _L)] += P
        return m, 0.5 * (C + C.T)

    @staticmethod
    def _scale(xn: np.ndarray, ml: np.ndarray, P: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Standard deviations ``(6,)`` of the mixture (the diagonal of its covariance)."""
        var = np.empty(6)
        d = xn - w @ xn
        var[_N] = w @ (d * d)
        d = ml - w @ ml
        var[_L] = w @ (d * d) + np.diag(P)
        return np.sqrt(np.clip(var, 0.0, None))

    def mean(self) -> np.ndarray:
        """Mixture mean ``sum_i w_i (xn_i, m_i)``, shape ``(6,)``.

        Returns
        -------
        numpy.ndarray
        """
        self._require()
        m = np.empty(6)
        m[_N] = self._w @ self._xn
        m[_L] = self._w @ self._ml
        return m

    def cov(self) -> np.ndarray:
        """Mixture covariance, shape ``(6, 6)``: the weighted covariance of the
        pairs ``(xn_i, m_i)`` plus ``P`` in the linear block.

        Returns
        -------
        numpy.ndarray
        """
        self._require()
        if self._cov is None:
            self._cov = self._moments(self._xn, self._ml, self._P, self._w)[1]
        return self._cov.copy()

    def most_likely(self, ns: int, rng: np.random.Generator | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``ns`` pairs ``(xn_i, m_i)`` of largest weight, weights renormalised
        (ties broken at random with ``rng``, :mod:`sqp_tan.estimation.planning_set`):
        ``(particles (ns, 6), weights (ns,))``, copies by decreasing weight; raises
        :class:`~sqp_tan.errors.ParameterError` unless ``1 <= ns <= N``."""
        from .planning_set import planning_set

        return planning_set(self.particles, self._lw, self._check_ns(ns), rng, "most_likely")

    def planning_set(self, ns: int, rng: np.random.Generator | None, rule: str = "most_likely"
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Full 6-D particles for the planner.

        Rule: ``ns`` particles chosen by the planning-set ``rule``
        (:mod:`sqp_tan.planning_set`; default the largest weights, renormalised,
        ties broken at random); for each, the horizontal position ``xn_i`` and a
        draw of the linear part from its conditional Gaussian,
        ``xl_i ~ N(m_i, P)``, with ``rng``. Over the draws the set has the
        mixture's moments restricted to those particles, so the planner sees the
        altitude and velocity uncertainty that :meth:`most_likely` (the means
        only) would hide.

        Parameters
        ----------
        ns : int
            Number of particles, ``1 <= ns <= N``.
        rng : numpy.random.Generator
            Source of the draws (the filter's own generator is not touched).
        rule : str
            ``"most_likely"`` or ``"systematic"``.

        Returns
        -------
        particles : numpy.ndarray (ns, 6)
        weights : numpy.ndarray (ns,)

        Raises
        ------
        ParameterError
            If ``ns`` is not an integer in ``[1, N]``.
        """
        from .planning_set import get_planning_set

        rng = as_generator(rng)
        idx, w = get_planning_set(rule)(self._lw, self._check_ns(ns), rng)
        L = _sqrt_psd(self._P)
        x = np.empty((idx.size, 6))
        x[:, _N] = self._xn[idx]
        x[:, _L] = self._ml[idx] + rng.standard_normal((idx.size, L.shape[1])) @ L.T
        return x, np.asarray(w, dtype=np.float64)

    # ------------------------------------------------------------- prediction
    def predict(self, u: ArrayLike) -> None:
        """Time update: sample ``xn'`` and condition the linear part on the transition.

        See step 2 of the module docstring (SGN05, eqs. (22)-(24) with correlated
        noise).

        Parameters
        ----------
        u : array_like (3,)
            Control (acceleration) applied over the step.

        Raises
        ------
        ShapeError
            If ``u`` has the wrong shape or is not finite.
        """
        self._require()
        u = as_array("u", u, (self.nu,))
        xn, ml, P = self._xn, self._ml, self._P
        An, Qn = self._An, self._Qn
        Nn = An @ P @ An.T + Qn                        # covariance of xn' given xn, z
        Ln = _sqrt_psd(Nn)                             # (2, r)
        M = P @ An.T @ pinv_psd(Nn)                   # gain of the measurement zeta of xl
        IMA = np.eye(4) - M @ An
        P_c = IMA @ P @ IMA.T + M @ Qn @ M.T           # Joseph form
        P_new = self._Abar @ P_c @ self._Abar.T + self._Qbar
        # zeta = xn' - fn(xn) = An m + Ln eps;  m' = Abar (m + M (zeta - An m)) + D zeta + fl
        #      = m G1^T + zeta G2^T + fl,  G1 = Abar (I - M An),  G2 = Abar M + D;
        # both from one product [m, eps] @ K (4 + r, 6)
        G1 = self._Abar @ IMA
        G2 = self._Abar @ M + self._D
        K = np.zeros((4 + Ln.shape[1], 6))
        K[:4, :2] = An.T
        K[:4, 2:] = G1.T + An.T @ G2.T
        K[4:, :2] = Ln.T
        K[4:, 2:] = Ln.T @ G2.T
        eps = self.rng.standard_normal((xn.shape[0], Ln.shape[1]))
        out = np.hstack([ml, eps]) @ K
        xn_new = out[:, :2] + self._Bn @ u
        xn_new += xn if self._Fnn_eye else xn @ self._Fnn.T
        ml_new = out[:, 2:] + self._Bl @ u
        if np.any(self._Fln):
            ml_new += xn @ self._Fln.T
        self._xn, self._ml, self._P = xn_new, ml_new, 0.5 * (P_new + P_new.T)
        self._cov = None
        if self.options.move == "mh":
            # each particle's past, for the MH move after the next update: the mean
            # ``mu`` of xn' given it, and ml' = b + (xn' - c) G2^T as a function of xn'
            c = (xn if self._Fnn_eye else xn @ self._Fnn.T) + self._Bn @ u
            b = ml @ G1.T + self._Bl @ u
            if np.any(self._Fln):
                b = b + xn @ self._Fln.T
            self._past = {"c": c, "mu": c + ml @ An.T, "b": b, "G2": G2,
                          "Ninv": pinv_psd(Nn), "Ln": Ln, "P_pred": self._P}

    # ----------------------------------------------------------------- update
    def _residual(self, z: float, xn: np.ndarray, ml: np.ndarray) -> np.ndarray:
        """``z - h(xn) - C m`` per particle; non-finite where the map gives no height."""
        with np.errstate(invalid="ignore"):
            h = np.asarray(self.measurement.terrain.height(xn), dtype=np.float64)
            return z - (ml[:, 0] - h)

    def _loglik(self, r: np.ndarray, P00: float, phi: float) -> np.ndarray:
        """``log p(z | xn_i)^phi`` of the marginal model (R/phi variance form)."""
        R = self._R
        S = P00 + R / phi
        const = -0.5 * phi * (_LOG2PI + math.log(R)) + 0.5 * (_LOG2PI + math.log(R / phi))
        with np.errstate(over="ignore", invalid="ignore"):
            ll = const - 0.5 * (r * r / S + _LOG2PI + math.log(S))
        return np.where(np.isfinite(ll), ll, -np.inf)

    def _kalman(self, r, ml, P, phi):
        """Kalman update of every ``m_i`` and of ``P`` with noise variance ``R / phi``."""
        ok = np.isfinite(r)  # particles off the map have weight 0; keep their means finite
        S = P[0, 0] + self._R / phi
        K = P[:, 0] / S
        ml = ml + np.where(ok, r, 0.0)[:, None] * K
        P = P - S * np.outer(K, K)
        return ml, 0.5 * (P + P.T)

    def update(self, z: float) -> UpdateInfo:
        """Weight the particles by the measurement ``z``, update the Kalman means and ``P``.

        Parameters
        ----------
        z : float
            Height above ground (m). NaN or inf: no update, a
            :class:`~sqp_tan.errors.MeasurementWarning`, ``skipped=True``.

        Returns
        -------
        UpdateInfo
            With ``mean`` and ``cov``: the mixture moments of the posterior
            before any final resampling.

        Raises
        ------
        FilterCollapseError
            If the likelihood is zero or not finite for every particle; the filter
            is then unchanged.
        ShapeError
            If ``z`` is not a scalar.
        """
        zf, ess0, skipped = self._read_measurement(z)
        if skipped is not None:
            return skipped

        opt = self.options
        n = self.n_particles
        xn, ml, P = self._xn, self._ml, self._P
        lw = self._lw
        r = self._residual(zf, xn, ml)
        ll_full = self._loglik(r, P[0, 0], 1.0)
        if not np.isfinite(ll_full).any():
            raise FilterCollapseError(
                f"the likelihood of z={zf!r} is zero or not finite for all {n} particles; "
                "the filter is unchanged. Check the measurement (outlier?) and that the "
                "cloud lies on the map, or re-initialise.")
        ess_full = _ess_of(lw + ll_full)

        prior_scale = self._scale(xn, ml, P, self._w)
        stages, log_ev, floor_used, remaining = 0, 0.0, False, 1.0
        if (opt.tempering and opt.regularize and opt.move == "jitter"
                and ess_full < opt.tempering_ess * n):
            stage = MPFStages(self, zf, xn, ml, P, r, prior_scale)
            lw, remaining, stages, log_ev, floor_used = stage.run(lw, n, opt)
            xn, ml, P, r = stage.xn, stage.ml, stage.P, stage.r
        lw_post = lw + self._loglik(r, P[0, 0], remaining)
        s = _logsumexp(lw_post)
        if not np.isfinite(s):  # only possible after a stage moved the cloud off the map
            raise FilterCollapseError(
                f"the likelihood of z={zf!r} is zero for every particle after "
                f"{stages} tempering stages; the filter is unchanged.")
        log_ev += s
        lw_post = lw_post - s
        ml, P = self._kalman(r, ml, P, remaining)
        w_post = np.exp(lw_post)
        ess_after = float(1.0 / np.dot(w_post, w_post))
        post_mean, post_cov = self._moments(xn, ml, P, w_post)
        post_mean.flags.writeable = False
        post_cov.flags.writeable = False

        collapse = False
        resample_now = self._should_resample(ess_after)
        if resample_now:
            collapse = self._collapsed(ess_after, post_cov, prior_scale)
            if opt.move == "mh":
                xn, ml = self._resample_mh(zf, xn, ml, P, w_post)
                flo = False
            else:
                xn, ml, flo = self._resample_move(xn, ml, P, lw_post, prior_scale, w_post)
            floor_used |= flo
            lw_post = np.full(n, -math.log(n))
            w_post = None

        self._set(xn, ml, P, lw_post, w_post)
        if not resample_now:
            self._cov = post_cov
        return self._finish_update(ess0, ess_after, ess_full, resample_now, stages, collapse,
                                   log_ev, floor_used, post_mean, post_cov)

    # --------------------------------------------------------------- helpers
    def _resample_move(self, xn, ml, P, lw, scale, w=None):
        """Resample the pairs by the normalised ``lw``, then regularise ``xn``.

        The jitter ``delta ~ N(0, h^2 C_n)`` of ``xn`` (after Liu & West
        shrinkage) moves each conditional mean by ``G (xn_new - xn_old)``,
        ``G = C_mn C_n^+`` its regression on ``xn``: this keeps the weighted mean
        and the full covariance of the pairs (see the module docstring).
        """
        opt = self.options
        n = xn.shape[0]
        if w is None:
            w = np.exp(lw)
        w = w / w.sum()
        idx = self._resample(w, self.rng, n)
        xr, mr = np.take(xn, idx, axis=0), np.take(ml, idx, axis=0)
        if not opt.regularize:
            return xr, mr, False
        mu_n, mu_l = w @ xn, w @ ml
        dn, dl = xn - mu_n, ml - mu_l
        Cn = (dn.T * w) @ dn
        h = opt.bandwidth_scale * silverman_bandwidth(n, 2)
        if opt.bandwidth == "local":
            return (*self._local_move(xn, ml, w, Cn, idx, xr, mr, h, scale),
                    opt.jitter_floor > 0)
        Cln = (dl.T * w) @ dn
        Cn_j, floored = floor_cov(0.5 * (Cn + Cn.T), scale[_N], opt.jitter_floor)
        G = Cln @ pinv_psd(Cn)
        new = xr
        if opt.shrinkage and h < 1.0:
            a = math.sqrt(1.0 - h * h)
            new = a * xr + (1.0 - a) * mu_n
        L = _sqrt_psd(Cn_j)
        if L.shape[1]:
            new = new + self.rng.standard_normal((n, L.shape[1])) @ (h * L).T
        mr = mr + (new - xr) @ G.T
        return new, mr, floored

    def _resample_mh(self, z, xn, ml, P, w):
        """Resample, then MH moves of each ``xn`` (:func:`._mpf_parts.mh_resample_move`)."""
        return mh_resample_move(self, z, xn, ml, P, w)

    def _local_move(self, xn, ml, w, Cn, idx, xr, mr, h, scale):
        """``bandwidth="local"`` (:func:`._mpf_parts.local_move`)."""
        return local_move(self, xn, ml, w, Cn, idx, xr, mr, h, scale)

    def __repr__(self) -> str:
        return (f"MarginalizedParticleFilter(n_particles={self.n_particles}, "
                f"resampling={self.options.resampling!r})")

