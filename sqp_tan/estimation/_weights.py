"""Log-weight and covariance helpers shared by the particle filters (internal)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validation import as_array, as_generator, positive_int
from ..errors import FilterWarning, MeasurementWarning, ParameterError, ShapeError
from .resampling import get_resampler

if TYPE_CHECKING:
    from ..world.dynamics import Dynamics
    from ..world.measurement import Altimeter
    from .options import FilterOptions


def logsumexp(a: np.ndarray) -> float:
    """``log sum exp(a)``, stable; ``-inf`` if every entry is ``-inf``."""
    m = a.max()
    if not np.isfinite(m):
        return float(m)
    return float(m + np.log(np.exp(a - m).sum()))


def ess_of(lw: np.ndarray) -> float:
    """Effective sample size ``(sum w)^2 / sum w^2`` of unnormalised log-weights."""
    m = lw.max()
    w = np.exp(lw - m)
    s = w.sum()
    return float(s * s / np.dot(w, w))


def sqrt_psd(C: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """Factor ``L`` (n, r) with ``L L^T = C`` after clipping negative eigenvalues."""
    C = 0.5 * (C + C.T)
    lam, V = np.linalg.eigh(C)
    keep = lam > rtol * max(float(lam.max()), 0.0)
    if not keep.any():
        return np.zeros((C.shape[0], 0))
    return V[:, keep] * np.sqrt(lam[keep])


def normalized_log_weights(log_weights: Any, m: int) -> np.ndarray:
    """Checked log-weights ``(m,)`` (default equal) shifted so that ``logsumexp = 0``."""
    if log_weights is None:
        return np.full(m, -math.log(m))
    lw = as_array("log_weights", log_weights, (m,), finite=False)
    if np.isnan(lw).any() or np.isposinf(lw).any():
        raise ParameterError("log_weights must not contain NaN or +inf")
    s = logsumexp(lw)
    if not np.isfinite(s):
        raise ParameterError("every log-weight is -inf: no particle has weight")
    return lw - s


def largest_phi(ess_at: Callable[[float], float], hi: float, target: float) -> float:
    """Largest tempering fraction ``phi`` in ``(0, hi]`` with ``ess_at(phi) >= target``.

    Bisection, 20 halvings (``phi`` to 1e-6 relative: plenty for an ESS target),
    never below ``1e-6 hi``. ``ess_at(phi)`` is the ESS after applying the fraction
    ``phi`` of the likelihood, decreasing in ``phi``.
    """
    lo_p, hi_p = 0.0, hi
    for _ in range(20):
        mid = 0.5 * (lo_p + hi_p)
        if ess_at(mid) >= target:
            lo_p = mid
        else:
            hi_p = mid
    return max(lo_p, 1e-6 * hi)


class TemperingStages:
    """How one filter applies its likelihood in stages (progressive correction).

    A filter that tempers subclasses this with its own state (the cloud it moves)
    and implements the four steps; :meth:`run` is the one loop both filters use.
    ``phi`` is a fraction of the likelihood, ``lw`` the normalised log-weights.
    """

    def ess_rest(self, lw: np.ndarray, remaining: float) -> float:
        """ESS if the ``remaining`` fraction were applied in one step."""
        raise NotImplementedError

    def ess_search(self, lw: np.ndarray) -> Callable[[float], float]:
        """``phi -> ESS`` after applying ``phi`` (the function :func:`largest_phi` searches)."""
        raise NotImplementedError

    def tempered(self, lw: np.ndarray, phi: float) -> np.ndarray:
        """Unnormalised log-weights after applying ``phi`` of the likelihood."""
        raise NotImplementedError

    def move(self, phi: float, lw: np.ndarray) -> bool:
        """Resample by ``lw`` (normalised) and move the cloud after a stage of ``phi``;
        returns whether the jitter floor was applied."""
        raise NotImplementedError

    def run(self, lw: np.ndarray, n: int, options: FilterOptions
            ) -> tuple[np.ndarray, float, int, float, bool]:
        """Apply stages until the rest can be applied in one step (or ``max_stages - 1``
        stages are done); returns ``(lw, remaining, stages, log_evidence, floor_used)``.

        Each stage applies the largest fraction that keeps ``stage_ess`` of the ESS
        it starts with, then resamples and moves the cloud; the rest is applied once
        its ESS would stay above ``tempering_ess * n``.
        """
        stages, log_ev, floor_used, remaining = 0, 0.0, False, 1.0
        while stages < options.max_stages - 1:
            target = options.stage_ess * ess_of(lw)
            if self.ess_rest(lw, remaining) >= options.tempering_ess * n:
                break  # the rest can be applied in one step
            phi = largest_phi(self.ess_search(lw), remaining, target)
            lw_s = self.tempered(lw, phi)
            s = logsumexp(lw_s)
            log_ev += s
            floor_used |= self.move(phi, lw_s - s)
            lw = np.full(n, -math.log(n))
            remaining -= phi
            stages += 1
        return lw, remaining, stages, log_ev, floor_used


def spread_collapsed(C: np.ndarray, scale: np.ndarray, threshold: float) -> bool:
    """Whether the smallest standard deviation of ``C``, in units of ``scale``, is below
    ``threshold`` (components with zero scale are ignored)."""
    ok = scale > 0
    C = C[np.ix_(ok, ok)] / np.outer(scale[ok], scale[ok])
    lam = np.linalg.eigvalsh(C)
    return bool(np.sqrt(max(lam.min(), 0.0)) < threshold)


def floor_cov(C: np.ndarray, scale: np.ndarray, floor: float) -> tuple[np.ndarray, bool]:
    """Raise the eigenvalues of ``C``, in units of ``scale``, to ``floor^2``.

    Returns the (possibly) raised matrix and whether the floor was applied.
    """
    f2 = floor ** 2
    ok = scale > 0
    if f2 == 0 or not ok.any():
        return C, False
    s = scale[ok]
    sub = C[np.ix_(ok, ok)] / np.outer(s, s)
    lam, V = np.linalg.eigh(0.5 * (sub + sub.T))
    if lam.min() >= f2:
        return C, False
    out = C.copy()
    out[np.ix_(ok, ok)] = ((V * np.maximum(lam, f2)) @ V.T) * np.outer(s, s)
    return out, True


class WeightedCloud:
    """The read-only weight views and the update bookkeeping both particle filters share.

    A subclass starts with ``_lw = None`` (no particles yet) and stores its
    weights with ``_set_weights`` (normalised log-weights ``_lw``, weights ``_w``,
    a cached ``_ess``, ``None`` when stale); the counters ``_diag``, the
    ``_warned_collapse`` flag and ``last_info`` come from ``_start_counters``;
    it names itself in
    ``_label`` and its advice after a collapse in ``_collapse_advice()``, and
    gives the class of its update records in ``_info_type``
    (:class:`~sqp_tan.filter.UpdateInfo`; a class attribute, so that this module
    needs nothing from the filters).
    """

    _label = "particle filter"
    _info_type: type
    options: FilterOptions
    # the weights (``None`` until the first initialize / set_particles: see _require)
    _lw: np.ndarray
    _w: np.ndarray
    _ess: float | None

    def _init_cloud(self, dynamics: Dynamics, measurement: Altimeter, n_particles: int,
                    rng: np.random.Generator | int, options: FilterOptions | None,
                    options_type: type[FilterOptions]) -> None:
        """The constructor's common part: models, size, generator, options, resampler.

        ``options`` ``None`` gives ``options_type()``; another type is a TypeError.
        """
        self.dynamics = dynamics
        self.measurement = measurement
        self.n_particles = positive_int("n_particles", n_particles)
        self.rng = as_generator(rng)
        if options is None:
            options = options_type()
        if not isinstance(options, options_type):
            raise TypeError(
                f"options must be a {options_type.__name__}; got {type(options).__name__}")
        self.options = options
        self._resample = get_resampler(options.resampling)

    def _set_weights(self, lw: np.ndarray, w: np.ndarray | None = None) -> None:
        """Store normalised log-weights ``lw`` and weights ``w`` (``exp(lw)`` when not
        given), read-only; the cached ESS is stale."""
        self._lw = lw
        self._w = np.exp(lw) if w is None else w
        self._lw.flags.writeable = False
        self._w.flags.writeable = False
        self._ess = None

    def _require(self) -> None:
        if self._lw is None:
            raise RuntimeError("the filter has no particles: call initialize(m0, P0) "
                               "or set_particles(...) first")

    def _check_ns(self, ns: int) -> int:
        """``ns`` checked as a planning-set size, ``1 <= ns <= N``."""
        self._require()
        ns = positive_int("ns", ns)
        if ns > self.n_particles:
            raise ParameterError(
                f"ns must be <= the number of particles {self.n_particles}; got {ns}")
        return ns

    def _should_resample(self, ess_after: float) -> bool:
        """Resample after an update: always at ``ess_threshold = 1``, else below it."""
        opt = self.options
        return opt.ess_threshold >= 1.0 or ess_after < opt.ess_threshold * self.n_particles

    def _collapsed(self, ess_after: float, cov: np.ndarray, prior_scale: np.ndarray) -> bool:
        """Weight degeneracy (ESS below ``collapse_ess N``) or spread collapse."""
        opt = self.options
        if ess_after < opt.collapse_ess * self.n_particles:
            return True
        return opt.collapse_spread > 0 and spread_collapsed(cov, prior_scale,
                                                            opt.collapse_spread)

    def _finish_update(self, ess0: float, ess_after: float, ess_full: float, resampled: bool,
                       stages: int, collapse: bool, log_ev: float, floor_used: bool,
                       mean: np.ndarray, cov: np.ndarray) -> Any:
        """Count a finished update and return (and keep) its record."""
        self._count_update(stages, resampled, floor_used, collapse, ess_after)
        info = self._info_type(ess0, ess_after, bool(resampled), stages, bool(collapse), False,
                               float(log_ev), ess_full if stages else ess_after,
                               bool(floor_used), mean=mean, cov=cov)
        self.last_info = info
        return info

    def _start_counters(self) -> None:
        self._warned_collapse = False
        self.last_info = None
        self._diag = {"updates": 0, "skipped": 0, "resamples": 0, "tempered_updates": 0,
                      "tempering_stages": 0, "collapses": 0, "jitter_floor_applied": 0}

    def _collapse_advice(self) -> str:
        return "consider more particles"

    def _skipped_moments(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``(mean, cov)`` reported by a skipped update (``None``: the caller's own)."""
        return None, None

    def _read_measurement(self, z: object) -> tuple[Any, float, Any]:
        """Start an update: check ``z`` and the ESS before it.

        Returns ``(zf, ess0, None)`` for a finite reading, else ``(None, ess0, info)``
        after warning (:class:`~sqp_tan.errors.MeasurementWarning`), counting the
        skip and storing the skipped update's ``info`` as ``last_info``.
        """
        self._require()
        try:
            z_arr = np.asarray(z, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"z must be a scalar measurement (a number); got {z!r}") from exc
        if z_arr.size != 1:
            raise ShapeError(f"z must be a scalar measurement; got shape {z_arr.shape}")
        zf = float(z_arr.reshape(()))
        ess0 = self.ess
        if math.isfinite(zf):
            return zf, ess0, None
        warnings.warn(f"measurement z={zf!r} is not finite: update skipped "
                      "(prediction only)", MeasurementWarning, stacklevel=3)
        self._diag["skipped"] += 1
        mean, cov = self._skipped_moments()
        info = self._info_type(ess0, ess0, False, 0, False, True, 0.0, ess0, mean=mean, cov=cov)
        self.last_info = info
        return None, ess0, info

    def _count_update(self, stages: int, resampled: bool, floor_used: bool,
                      collapse: bool, ess_after: float) -> None:
        """Count a finished update; warn once on the first collapse detection."""
        d = self._diag
        d["updates"] += 1
        d["resamples"] += stages + int(resampled)
        if stages:
            d["tempered_updates"] += 1
            d["tempering_stages"] += stages
        d["jitter_floor_applied"] += int(floor_used)
        if collapse:
            d["collapses"] += 1
            if not self._warned_collapse:
                self._warned_collapse = True
                warnings.warn(
                    f"{self._label} degeneracy detected (ESS {ess_after:.1f} of "
                    f"{self.n_particles} after the update, {stages} tempering stages): "
                    f"{self._collapse_advice()}. Further detections are only counted in "
                    "diagnostics['collapses'].", FilterWarning, stacklevel=3)

    @property
    def log_weights(self) -> np.ndarray:
        """Normalised log-weights (``logsumexp = 0``), shape ``(N,)``, read-only."""
        self._require()
        return self._lw

    @property
    def weights(self) -> np.ndarray:
        """Normalised weights (sum 1), shape ``(N,)``, read-only."""
        self._require()
        return self._w

    @property
    def ess(self) -> float:
        """Effective sample size ``1 / sum w_i^2`` of the current weights."""
        self._require()
        if self._ess is None:
            self._ess = float(1.0 / np.dot(self._w, self._w))
        return self._ess

    @property
    def diagnostics(self) -> dict[str, int]:
        """Counters since construction (a copy): ``updates`` (non-skipped),
        ``skipped``, ``resamples`` (including those between tempering stages),
        ``tempered_updates``, ``tempering_stages`` (total), ``collapses``
        (detections) and ``jitter_floor_applied``."""
        return dict(self._diag)
