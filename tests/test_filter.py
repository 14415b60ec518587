"""Tests of sqp_tan.estimation.filter.ParticleFilter: exactness against the Kalman filter on a
planar map, missing measurements, collapse, estimates, options and bad input."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from _filter_cases import (
    H0,
    H_LIN,
    M0,
    P0,
    SLOPE,
    R,
    ideal_ess_fraction,
    kalman_predicted,
    make_filter,
    planar_dynamics,
    planar_flight,
)

from sqp_tan.errors import (
    FilterCollapseError,
    FilterWarning,
    MeasurementWarning,
    ParameterError,
    ShapeError,
    UnknownNameError,
)
from sqp_tan.estimation.filter import (
    FilterOptions,
    ParticleFilter,
    UpdateInfo,
    silverman_bandwidth,
)
from sqp_tan.estimation.resampling import RESAMPLERS
from sqp_tan.world.measurement import Altimeter
from sqp_tan.world.terrain import DefaultTerrain, PlanarTerrain


def _pf(n=500, seed=0, options=None, terrain=None, R_=R, dyn=None):
    return make_filter(ParticleFilter, n, seed, options, terrain, R_, dyn)


class _ConstLik:
    """Measurement stub whose log-likelihood is a fixed function of the particle index."""

    def __init__(self, fn):
        self.fn = fn

    def loglik(self, z, x, temper=1.0):
        return temper * self.fn(np.asarray(x))


# ---------------------------------------------------------------- Kalman check
def _kalman_comparison(seed, R_filter=R, options=None, n=10_000, T=10):
    """Normalised PF-vs-KF errors of the mean and of the variances, at k = 0..T.

    Tolerance model: the Monte Carlo error of the PF after k updates has variance
    about ``sigma_k^2 * sum_{j<=k} 1/ESS_j`` (each importance step adds ``1/ESS_j``
    relative error, and resampling keeps it), with ``ESS_j = N * f_j`` and ``f_j``
    the ideal fraction from the Kalman filter. Returned are
    ``(m_pf - m_kf) / (sigma_kf * sqrt(sum 1/ESS_j))`` and
    ``(var_pf / var_kf - 1) / sqrt(2 sum 1/ESS_j)`` (relative error of a variance
    estimate ~ sqrt(2 / ESS)), shape (T+1, 6) each.
    """
    dyn, u, zs, kf = planar_flight(seed, T)
    pf = ParticleFilter(dyn, Altimeter(PlanarTerrain(SLOPE, H0), R_filter), n,
                        np.random.default_rng(seed + 1),
                        options or FilterOptions(regularize=False))
    pf.initialize(M0, P0)
    zm, zc = [], []
    acc = 0.0
    for k in range(T + 1):
        if k:
            pf.predict(u[k - 1])
        mp, Pp = kalman_predicted(dyn, kf, u, k)
        acc += 1.0 / (n * ideal_ess_fraction(H_LIN @ Pp @ H_LIN, zs[k] - (H_LIN @ mp - H0)))
        pf.update(zs[k])
        sd = np.sqrt(np.diag(kf.cov[k]))
        zm.append((pf.mean() - kf.mean[k]) / (sd * np.sqrt(acc)))
        zc.append((np.diag(pf.cov()) / np.diag(kf.cov[k]) - 1) / np.sqrt(2 * acc))
    return np.array(zm), np.array(zc)


# Thresholds: over 40 seeds the correct filter reached at most 3.6 (means) and 4.8
# (variances, heavier-tailed); 5 and 6 leave a margin, while R four times too large
# or too small gives at least 11 / 14 on the means for every seed tried.
MEAN_TOL, VAR_TOL = 5.0, 6.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_kalman_filter_on_planar_terrain(seed):
    zm, zc = _kalman_comparison(seed)
    np.testing.assert_allclose(zm, 0.0, rtol=0, atol=MEAN_TOL)
    np.testing.assert_allclose(zc, 0.0, rtol=0, atol=VAR_TOL)


@pytest.mark.parametrize("factor", [4.0, 0.25])
def test_kalman_check_detects_a_wrong_filter(factor):
    # The same check must fail when the filter uses a wrong measurement variance.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FilterWarning)
        zm, _ = _kalman_comparison(0, R_filter=factor * R)
    assert np.abs(zm).max() > 2 * MEAN_TOL


def test_regularised_filter_close_to_kalman():
    # With jitter (and shrinkage) the PF is only approximately exact; the moments
    # still agree with the KF to a few Monte Carlo units.
    zm, zc = _kalman_comparison(0, options=FilterOptions())
    np.testing.assert_allclose(zm, 0.0, rtol=0, atol=2 * MEAN_TOL)
    np.testing.assert_allclose(zc, 0.0, rtol=0, atol=2 * VAR_TOL)


def test_log_evidence_matches_kalman_predictive():
    # log p(z_0) = log N(z_0; H m0 - h0, H P0 H^T + R) in the linear-Gaussian case.
    pf = _pf(n=20_000, seed=3)
    z = 975.0
    info = pf.update(z)
    s = H_LIN @ P0 @ H_LIN + R
    r = z - (H_LIN @ M0 - H0)
    exact = -0.5 * r * r / s - 0.5 * np.log(2 * np.pi * s)
    np.testing.assert_allclose(info.log_evidence, exact, rtol=0, atol=0.05)


# ------------------------------------------------------------ state handling
def test_initialize_moments_and_normalisation():
    pf = _pf(n=20_000, seed=1)
    sd = np.sqrt(np.diag(P0))
    np.testing.assert_allclose((pf.mean() - M0) / sd, 0.0, rtol=0, atol=5 / np.sqrt(20_000))
    np.testing.assert_allclose(np.diag(pf.cov()) / np.diag(P0), 1.0, rtol=0,
                               atol=5 * np.sqrt(2 / 20_000))
    np.testing.assert_allclose(pf.weights.sum(), 1.0, rtol=1e-12)
    np.testing.assert_allclose(pf.ess, 20_000, rtol=1e-9)
    assert pf.particles.shape == (20_000, 6) and pf.particles.dtype == np.float64


def test_update_keeps_log_weights_normalised():
    pf = _pf(options=FilterOptions(ess_threshold=0.01))
    info = pf.update(985.0)
    assert not info.resampled
    lw = pf.log_weights
    np.testing.assert_allclose(np.log(np.exp(lw - lw.max()).sum()) + lw.max(), 0.0, atol=1e-12)
    np.testing.assert_allclose(pf.weights, np.exp(lw), rtol=1e-12)
    np.testing.assert_allclose(pf.ess, 1 / np.sum(pf.weights**2), rtol=1e-12)
    np.testing.assert_allclose(info.ess_after, pf.ess, rtol=1e-12)


def test_views_are_read_only_and_inputs_not_mutated():
    pf = _pf()
    with pytest.raises(ValueError):
        pf.particles[0, 0] = 1.0
    with pytest.raises(ValueError):
        pf.weights[0] = 1.0
    x = np.random.default_rng(0).standard_normal((50, 6))
    lw = np.zeros(50)
    x0, lw0, m0, p0 = x.copy(), lw.copy(), M0.copy(), P0.copy()
    pf.set_particles(x, lw)
    pf.predict(np.ones(3))
    pf.update(990.0)
    pf.initialize(M0, P0)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(lw, lw0)
    np.testing.assert_array_equal(M0, m0)
    np.testing.assert_array_equal(P0, p0)


def test_set_particles_normalises_and_resizes():
    pf = _pf(n=100)
    x = np.arange(18.0).reshape(3, 6)
    pf.set_particles(x, [0.0, np.log(2.0), -np.inf])
    assert pf.n_particles == 3
    np.testing.assert_allclose(pf.weights, [1 / 3, 2 / 3, 0.0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(pf.mean(), (x[0] + 2 * x[1]) / 3, rtol=1e-12)


def test_predict_noise_lives_in_the_range_of_singular_Q():
    dyn = planar_dynamics(sigma_a=0.2)
    pf = _pf(n=40_000, seed=5, dyn=dyn)
    before = pf.particles.copy()
    u = np.array([0.1, -0.2, 0.05])
    pf.predict(u)
    noise = pf.particles - dyn.step(before, u)
    # xi = B a with a ~ N(0, sigma_a^2 I): the residual off the range of B is zero ...
    a, *_ = np.linalg.lstsq(dyn.B, noise.T, rcond=None)
    np.testing.assert_allclose(dyn.B @ a, noise.T, rtol=0, atol=1e-9)
    # ... and the sample covariance of a is sigma_a^2 I (5 standard errors).
    np.testing.assert_allclose(np.cov(a), 0.04 * np.eye(3), rtol=0,
                               atol=5 * 0.04 * np.sqrt(2 / 40_000))


def test_same_seed_same_result():
    runs = []
    for _ in range(2):
        pf = _pf(seed=42, terrain=DefaultTerrain())
        for z in (880.0, 870.0, 905.0):
            pf.update(z)
            pf.predict(np.zeros(3))
        runs.append(pf.particles.copy())
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("name", sorted(RESAMPLERS))
def test_every_resampler_runs(name):
    pf = _pf(options=FilterOptions(resampling=name, ess_threshold=1.0))
    info = pf.update(985.0)
    assert info.resampled
    np.testing.assert_allclose(pf.weights, 1 / 500, rtol=1e-12)


# ------------------------------------------------------------- missing data
@pytest.mark.parametrize("z", [np.nan, np.inf, -np.inf])
def test_non_finite_measurement_is_skipped(z):
    pf = _pf()
    before = pf.particles.copy()
    lw = pf.log_weights.copy()
    with pytest.warns(MeasurementWarning, match="not finite"):
        info = pf.update(z)
    assert isinstance(info, UpdateInfo)
    assert info.skipped and not info.resampled and info.log_evidence == 0.0
    np.testing.assert_array_equal(pf.particles, before)
    np.testing.assert_array_equal(pf.log_weights, lw)
    assert pf.diagnostics["skipped"] == 1 and pf.diagnostics["updates"] == 0


# ----------------------------------------------------------------- collapse
def test_total_likelihood_collapse_raises_and_keeps_state():
    pf = _pf()
    before = pf.particles.copy()
    # r^2 overflows to inf: every log-likelihood is -inf
    with np.errstate(over="ignore"), pytest.raises(FilterCollapseError, match="every|all"):
        pf.update(1e200)
    np.testing.assert_array_equal(pf.particles, before)
    pf.set_particles(before, None)
    pf.measurement = _ConstLik(lambda x: np.full(x.shape[0], np.nan))
    with pytest.raises(FilterCollapseError):
        pf.update(0.0)
    assert np.all(np.isfinite(pf.mean()))


def test_partially_non_finite_likelihood_means_zero_weight():
    pf = _pf(n=10, options=FilterOptions(ess_threshold=0.01))
    x = np.zeros((10, 6))
    x[:, 0] = np.arange(10.0)
    pf.set_particles(x)
    pf.measurement = _ConstLik(lambda x: np.where(x[:, 0] < 5, 0.0, np.nan))
    pf.update(0.0)
    np.testing.assert_allclose(pf.weights, [0.2] * 5 + [0.0] * 5, rtol=1e-12, atol=0)


def test_tempering_prevents_degeneracy_and_is_counted():
    # A sharp likelihood (0.5 m) on a 100 m cloud: one-step ESS of a few particles.
    sharp = _ConstLik(lambda x: -0.5 * (x[:, 0] - 30.0) ** 2 / 0.25)
    pf = _pf(n=2000, seed=3)
    pf.measurement = sharp
    info = pf.update(0.0)
    assert info.tempering_stages >= 2
    assert info.ess_untempered < 20
    # the stages stopped before the cap, so the last stage met the tempering target
    assert info.tempering_stages < pf.options.max_stages - 1
    assert info.ess_after >= pf.options.tempering_ess * 2000 * 0.999
    assert not info.collapse_detected
    assert pf.diagnostics["tempered_updates"] == 1
    assert pf.diagnostics["tempering_stages"] == info.tempering_stages
    # the cloud now sits on the likelihood, with a spread of the order of its width
    np.testing.assert_allclose(pf.mean()[0], 30.0, rtol=0, atol=0.5)
    assert 0.1 < np.sqrt(pf.cov()[0, 0]) < 2.0


def test_plain_sir_collapse_is_detected_and_warned_once():
    sharp = _ConstLik(lambda x: -0.5 * (x[:, 0] - 30.0) ** 2 / 1e-4)
    pf = _pf(n=1000, seed=3, options=FilterOptions.plain_sir())
    pf.measurement = sharp
    with pytest.warns(FilterWarning, match="degeneracy"):
        info = pf.update(0.0)
    assert info.collapse_detected and info.resampled and info.tempering_stages == 0
    assert info.ess_after < 5
    with warnings.catch_warnings():
        warnings.simplefilter("error", FilterWarning)  # no second warning
        info2 = pf.update(0.0)
    assert info2.collapse_detected  # all particles identical: spread collapsed
    assert pf.diagnostics["collapses"] == 2


def test_plain_sir_options():
    o = FilterOptions.plain_sir()
    assert o.ess_threshold == 1.0 and not o.regularize and not o.tempering
    pf = _pf(options=o)
    before = pf.particles.copy()
    info = pf.update(985.0)
    assert info.resampled
    # no jitter: every particle is a copy of one before the update
    rows = {tuple(r) for r in before}
    assert all(tuple(r) in rows for r in pf.particles)


@pytest.mark.parametrize("shrinkage", [True, False])
def test_regularisation_jitter_bandwidth(shrinkage):
    # Resample a Gaussian cloud under a flat likelihood: with shrinkage the mean and
    # covariance are kept; without it the covariance grows by 1 + h^2 (Silverman h).
    n = 40_000
    C = np.diag([100.0, 50.0, 10.0, 1.0, 2.0, 0.5]) ** 2
    C[0, 3] = C[3, 0] = 0.5 * 100.0 * 1.0
    pf = ParticleFilter(planar_dynamics(), _ConstLik(lambda x: np.zeros(x.shape[0])), n,
                        np.random.default_rng(11),
                        FilterOptions(ess_threshold=1.0, shrinkage=shrinkage))
    pf.initialize(np.zeros(6), C)
    m0, C0 = pf.mean(), pf.cov()
    info = pf.update(0.0)
    assert info.resampled
    h2 = (FilterOptions().bandwidth_scale * silverman_bandwidth(n, 6)) ** 2
    expect = C0 if shrinkage else (1 + h2) * C0
    sd = np.sqrt(np.diag(C0))
    np.testing.assert_allclose((pf.mean() - m0) / sd, 0.0, rtol=0, atol=6 / np.sqrt(n))
    np.testing.assert_allclose(pf.cov() / np.outer(sd, sd), expect / np.outer(sd, sd),
                               rtol=0, atol=6 * np.sqrt(2 / n))


def test_jitter_floor_keeps_a_degenerate_cloud_alive():
    # All weight on one particle (a collapse): the weighted covariance is zero, yet
    # the floor makes the jitter a fraction of the prior spread.
    pf = _pf(n=1000, seed=2, options=FilterOptions(ess_threshold=1.0, tempering=False,
                                                   jitter_floor=0.05))
    sd_prior = np.sqrt(np.diag(pf.cov()))
    pf.measurement = _ConstLik(lambda x: np.where(np.arange(x.shape[0]) == 7, 0.0, -np.inf))
    with pytest.warns(FilterWarning):
        info = pf.update(0.0)
    assert info.jitter_floor_applied and info.collapse_detected
    h = FilterOptions().bandwidth_scale * silverman_bandwidth(1000, 6)
    np.testing.assert_allclose(np.sqrt(np.diag(pf.cov())) / sd_prior, 0.05 * h, rtol=0.15)


# ---------------------------------------------------------------- estimates
def test_most_likely_returns_renormalised_top_particles():
    pf = _pf(n=4)
    x = np.arange(24.0).reshape(4, 6)
    pf.set_particles(x, np.log([0.1, 0.4, 0.2, 0.3]))
    p, w = pf.most_likely(2)
    np.testing.assert_array_equal(p, x[[1, 3]])
    np.testing.assert_allclose(w, [0.4 / 0.7, 0.3 / 0.7], rtol=1e-12)
    p, w = pf.most_likely(4)
    np.testing.assert_array_equal(p, x[[1, 3, 2, 0]])
    np.testing.assert_allclose(w, [0.4, 0.3, 0.2, 0.1], rtol=1e-12)
    p[0, 0] = -1.0  # a copy
    assert pf.particles[1, 0] == 6.0


def test_mean_and_cov_are_weighted():
    pf = _pf(n=3)
    x = np.zeros((3, 6))
    x[:, 0] = [0.0, 1.0, 4.0]
    pf.set_particles(x, np.log([0.5, 0.25, 0.25]))
    np.testing.assert_allclose(pf.mean()[0], 1.25, rtol=1e-12)
    np.testing.assert_allclose(pf.cov()[0, 0], 0.5 * 1.25**2 + 0.25 * 0.0625 + 0.25 * 2.75**2,
                               rtol=1e-12)


# ---------------------------------------------------------------- bad input
def _make(**kw):
    args = dict(dynamics=planar_dynamics(), measurement=Altimeter(PlanarTerrain(), R),
                n_particles=10, rng=np.random.default_rng(0))
    args.update(kw)
    return ParticleFilter(**args)


def _call(args):
    what, kw = args
    if what == "ctor":
        return _make(**kw)
    if what == "options":
        return FilterOptions(**kw)
    pf = _make()
    pf.initialize(M0, P0)
    return getattr(pf, what)(**kw)


_NOT_PSD = np.diag([1.0, 1, 1, 1, 1, -1])
_NOT_SYM = np.eye(6) + np.triu(np.ones((6, 6)), 1)


@pytest.mark.parametrize("args, exc, match", [
    (("ctor", {"n_particles": 0}), ParameterError, "n_particles"),
    (("ctor", {"n_particles": -3}), ParameterError, "n_particles"),
    (("ctor", {"n_particles": 2.5}), ParameterError, "n_particles"),
    (("ctor", {"rng": "0"}), ParameterError, "Generator"),
    (("ctor", {"options": {"resampling": "systematic"}}), TypeError, "FilterOptions"),
    (("initialize", {"m0": np.zeros(5), "P0": P0}), ShapeError, "m0"),
    (("initialize", {"m0": M0, "P0": np.eye(5)}), ShapeError, "P0"),
    (("initialize", {"m0": M0, "P0": _NOT_PSD}), ParameterError, "positive semi-definite"),
    (("initialize", {"m0": M0, "P0": _NOT_SYM}), ParameterError, "symmetric"),
    (("initialize", {"m0": [0, 0, np.nan, 0, 0, 0], "P0": P0}), ShapeError, "finite"),
    (("set_particles", {"particles": np.zeros((10, 5))}), ShapeError, "particles"),
    (("set_particles", {"particles": np.zeros(6)}), ShapeError, "particles"),
    (("set_particles", {"particles": np.full((3, 6), np.nan)}), ShapeError, "finite"),
    (("set_particles", {"particles": np.zeros((3, 6)), "log_weights": np.zeros(4)}),
     ShapeError, "log_weights"),
    (("set_particles", {"particles": np.zeros((3, 6)), "log_weights": [0, np.nan, 0]}),
     ParameterError, "NaN"),
    (("set_particles", {"particles": np.zeros((3, 6)), "log_weights": [-np.inf] * 3}),
     ParameterError, "-inf"),
    (("predict", {"u": np.zeros(2)}), ShapeError, "u"),
    (("predict", {"u": np.zeros((1, 3))}), ShapeError, "u"),
    (("predict", {"u": [0, np.inf, 0]}), ShapeError, "finite"),
    (("update", {"z": np.zeros(2)}), ShapeError, "scalar"),
    (("most_likely", {"ns": 11}), ParameterError, "ns must be <="),
    (("most_likely", {"ns": 0}), ParameterError, "ns"),
    (("options", {"ess_threshold": 0.0}), ParameterError, r"ess_threshold.*\(0, 1\]"),
    (("options", {"ess_threshold": 1.5}), ParameterError, "ess_threshold"),
    (("options", {"ess_threshold": np.nan}), ParameterError, "ess_threshold"),
    (("options", {"resampling": "bogus"}), UnknownNameError, "systematic"),
    (("options", {"bandwidth_scale": 0.0}), ParameterError, "bandwidth_scale"),
    (("options", {"regularize": "yes"}), ParameterError, "regularize"),
    (("options", {"jitter_floor": -0.1}), ParameterError, "jitter_floor"),
    (("options", {"tempering_ess": 0.0}), ParameterError, "tempering_ess"),
    (("options", {"stage_ess": 1.0}), ParameterError, "stage_ess"),
    (("options", {"max_stages": 0}), ParameterError, "max_stages"),
    (("options", {"collapse_ess": 2.0}), ParameterError, "collapse_ess"),
    (("options", {"not_an_option": 1}), TypeError, "not_an_option"),
])
def test_bad_input(args, exc, match):
    with pytest.raises(exc, match=match):
        _call(args)


def test_needs_initialisation():
    with pytest.raises(RuntimeError, match="initialize"):
        _make().mean()


def test_options_are_frozen_and_serialisable():
    o = FilterOptions()
    with pytest.raises(AttributeError):
        o.ess_threshold = 0.3
    d = o.to_dict()
    assert d["resampling"] == "systematic" and d["ess_threshold"] == 0.5
    assert FilterOptions(**d) == o
