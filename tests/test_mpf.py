"""Tests of sqp_tan.estimation.mpf.MarginalizedParticleFilter: exactness against the Kalman filter
on a planar map (mean and full covariance), the update by hand, regularisation
moments, the planning set, guards, refusals, and NEES on the default map."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from _filter_cases import (
    DT,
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
)
from sqp_tan.estimation.filter import FilterOptions, ParticleFilter
from sqp_tan.estimation.mpf import MarginalizedParticleFilter
from sqp_tan.world.dynamics import (
    DoubleIntegrator,
    DragDoubleIntegrator,
    acceleration_noise_cov,
)
from sqp_tan.world.measurement import Altimeter
from sqp_tan.world.terrain import DefaultTerrain, PlanarTerrain


def _mpf(n=500, seed=0, options=None, terrain=None, R_=R, dyn=None):
    return make_filter(MarginalizedParticleFilter, n, seed, options, terrain, R_, dyn)


# ---------------------------------------------------------------- Kalman check
def _kalman_comparison(seed, R_filter=R, options=None, n=10_000, T=10):
    """Normalised MPF-vs-KF errors of the mean ``(T+1, 6)`` and covariance ``(T+1, 6, 6)``.

    Tolerance model (as for the particle filter in test_filter.py): after k updates
    the Monte Carlo error has relative variance about ``sum_{j<=k} 1/ESS_j``, with
    ``ESS_j = N f_j`` and ``f_j`` the ideal fraction (``_filter_cases.ideal_ess_fraction``).
    Returned are ``(m - m_kf) / (sigma_kf sqrt(sum))`` and ``(C - C_kf) / sqrt((C_ii
    C_jj + C_ij^2) sum)`` (the standard deviation of a Gaussian sample covariance
    from ESS draws), in absolute value. The ESS fractions use the KF's exact ``a``.
    """
    dyn, u, zs, kf = planar_flight(seed, T)
    f = MarginalizedParticleFilter(dyn, Altimeter(PlanarTerrain(SLOPE, H0), R_filter), n,
                                   np.random.default_rng(seed + 1),
                                   options or FilterOptions(regularize=False))
    f.initialize(M0, P0)
    zm, zc = [], []
    acc = 0.0
    for k in range(T + 1):
        if k:
            f.predict(u[k - 1])
        mp, Pp = kalman_predicted(dyn, kf, u, k)
        p33 = f.linear_cov[0, 0]
        a = max(H_LIN @ Pp @ H_LIN - p33, 1e-12)
        # the sampled part carries only the part ``a`` of the predicted-measurement
        # variance that varies between particles (the mixture's H C H minus the shared
        # P_33), and each particle's likelihood has variance P_33 + R
        acc += 1.0 / (n * ideal_ess_fraction(a, zs[k] - (H_LIN @ mp - H0), p33 + R))
        f.update(zs[k])
        Ck = kf.cov[k]
        v = np.diag(Ck)
        zm.append((f.mean() - kf.mean[k]) / np.sqrt(v * acc))
        zc.append((f.cov() - Ck) / np.sqrt((np.outer(v, v) + Ck**2) * acc))
    return np.abs(np.array(zm)), np.abs(np.array(zc))


# Thresholds: over 40 seeds the correct filter (plain and regularised options) reached
# at most 2.1 (means) and 2.7 (covariance entries); R four times too large or too small
# gives at least 14 on the means for every one of 20 seeds tried.
MEAN_TOL, COV_TOL = 4.0, 4.5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_kalman_filter_mean_and_full_covariance(seed):
    zm, zc = _kalman_comparison(seed)
    assert zm.max() < MEAN_TOL, zm.max(axis=0)
    assert zc.max() < COV_TOL, zc.max(axis=0)


def test_regularised_options_match_kalman_filter():
    zm, zc = _kalman_comparison(3, options=FilterOptions())
    assert zm.max() < MEAN_TOL, zm.max(axis=0)
    assert zc.max() < COV_TOL, zc.max(axis=0)


@pytest.mark.parametrize("factor", [4.0, 0.25])
def test_kalman_check_detects_a_wrong_filter(factor):
    zm, _ = _kalman_comparison(0, R_filter=factor * R)
    assert zm.max() > 2 * MEAN_TOL


def test_shared_riccati_is_the_kalman_covariance_on_a_flat_map():
    # On a flat map the horizontal position is not observed, and the linear part's
    # covariance must follow the exact Riccati recursion of the KF restricted to
    # (x3, v) conditioned on the sampled trajectory: compare the full 6-D KF with a
    # deterministic recursion run by hand (altimeter on x3, transition measurement).
    dyn = planar_dynamics()
    f = _mpf(n=50, terrain=PlanarTerrain((0.0, 0.0), H0))
    P = P0[2:, 2:].copy()  # P0 is diagonal: no xn/xl coupling
    np.testing.assert_allclose(f.linear_cov, P, rtol=1e-12)
    Fl, Fn, Q = dyn.F[2:, 2:], dyn.F[:2, 2:], dyn.Q
    for _ in range(3):
        S = P[0, 0] + R
        K = P[:, 0] / S
        P = P - S * np.outer(K, K)
        f.update(1000.0 - H0)
        np.testing.assert_allclose(f.linear_cov, P, rtol=1e-9, atol=1e-12)
        # time update: joint Gaussian of (zeta, xl') given xl ~ N(., P)
        Nn = Fn @ P @ Fn.T + Q[:2, :2]
        Cxz = Fl @ P @ Fn.T + Q[2:, :2]
        P = Fl @ P @ Fl.T + Q[2:, 2:] - Cxz @ np.linalg.solve(Nn, Cxz.T)
        f.predict(np.zeros(3))
        np.testing.assert_allclose(f.linear_cov, P, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------- update by hand
def test_update_by_hand_and_info_moments_before_resampling():
    f = _mpf(n=5, options=FilterOptions(ess_threshold=1.0, regularize=False))
    rs = np.random.default_rng(7)
    x = M0 + rs.normal(size=(5, 6)) * [50, 50, 5, 1, 1, 0.3]
    P = np.diag([16.0, 1.0, 1.0, 0.25])
    lw = np.log([0.1, 0.2, 0.3, 0.25, 0.15])
    f.set_particles(x, lw, linear_cov=P)
    z = 985.0
    h = H0 + SLOPE[0] * x[:, 0] + SLOPE[1] * x[:, 1]
    r = z - (x[:, 2] - h)
    S = P[0, 0] + R
    w = np.exp(lw) * np.exp(-0.5 * r**2 / S)
    w /= w.sum()
    K = P[:, 0] / S
    ml = x[:, 2:] + r[:, None] * K
    Pp = P - S * np.outer(K, K)
    xs = np.hstack([x[:, :2], ml])
    m = w @ xs
    C = ((xs - m).T * w) @ (xs - m)
    C[2:, 2:] += Pp
    info = f.update(z)
    assert info.resampled
    np.testing.assert_allclose(info.mean, m, rtol=1e-12)
    np.testing.assert_allclose(info.cov, C, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(f.linear_cov, Pp, rtol=1e-12)
    np.testing.assert_allclose(info.ess_after, 1 / np.sum(w**2), rtol=1e-10)
    # after resampling: every particle is a copy of one of the updated pairs
    got = f.particles
    assert all(np.any(np.all(np.isclose(g, xs, rtol=1e-12), axis=1)) for g in got)


def test_regularisation_keeps_mean_and_full_covariance():
    # a correlated cloud of pairs (xn, m), an uninformative reading, resampling at
    # every update: shrinkage + jitter + regression shift keep the moments.
    n = 40_000
    # a wide kernel (h = 0.68, shrinkage a = 0.73) makes a missing regression shift visible
    f = _mpf(n=n, R_=1e12, options=FilterOptions(ess_threshold=1.0, bandwidth_scale=4.0),
             seed=3)
    rs = np.random.default_rng(4)
    A = rs.normal(size=(6, 6)) * [30, 30, 5, 1, 1, 0.3]
    x = M0 + rs.standard_normal((n, 6)) @ A.T
    f.set_particles(x, linear_cov=np.eye(4))
    info = f.update(900.0)
    assert info.resampled
    m, C = info.mean, info.cov
    sd = np.sqrt(np.diag(C))
    np.testing.assert_allclose((f.mean() - m) / sd, 0.0, rtol=0, atol=6 / np.sqrt(n))
    corr = (f.cov() - C) / np.outer(sd, sd)
    np.testing.assert_allclose(corr, 0.0, rtol=0, atol=6 * np.sqrt(2 / n))
    # and the jitter really moved the particles (not just copies)
    assert np.unique(f.particles[:, 0]).size > 0.9 * n


# ---------------------------------------------------------------- planning set
def test_planning_set_draws_the_linear_part_from_the_conditional():
    f = _mpf(n=300, seed=5)
    f.update(985.0)
    ps, ws = f.most_likely(20)
    rng = np.random.default_rng(11)
    draws = [f.planning_set(20, rng) for _ in range(2000)]
    x = np.array([d[0] for d in draws])            # (2000, 20, 6)
    np.testing.assert_array_equal(x[:, :, :2], np.broadcast_to(ps[:, :2], x[:, :, :2].shape))
    for d in draws[:3]:
        np.testing.assert_allclose(d[1], ws, rtol=1e-12)
    e = (x[:, :, 2:] - ps[:, 2:]).reshape(-1, 4)  # linear part minus conditional means
    P = f.linear_cov
    sd = np.sqrt(np.diag(P))
    m = e.shape[0]
    np.testing.assert_allclose(e.mean(0) / sd, 0.0, rtol=0, atol=5 / np.sqrt(m))
    np.testing.assert_allclose(np.cov(e.T) / np.outer(sd, sd), P / np.outer(sd, sd),
                               rtol=0, atol=5 * np.sqrt(2 / m))
    # same generator state, same set; the filter's own generator is not touched
    state = f.rng.bit_generator.state
    a = f.planning_set(20, np.random.default_rng(1))[0]
    b = f.planning_set(20, np.random.default_rng(1))[0]
    np.testing.assert_array_equal(a, b)
    assert f.rng.bit_generator.state == state


# ---------------------------------------------------------------- guards
@pytest.mark.parametrize("z", [np.nan, np.inf])
def test_non_finite_measurement_is_skipped(z):
    f = _mpf()
    before, P = f.particles.copy(), f.linear_cov
    with pytest.warns(MeasurementWarning, match="not finite"):
        info = f.update(z)
    assert info.skipped and not info.resampled
    np.testing.assert_array_equal(f.particles, before)
    np.testing.assert_array_equal(f.linear_cov, P)
    assert f.diagnostics["skipped"] == 1 and f.diagnostics["updates"] == 0


def test_total_likelihood_collapse_raises_and_keeps_state():
    f = _mpf()
    before, P = f.particles.copy(), f.linear_cov
    with pytest.raises(FilterCollapseError, match="all"):
        f.update(1e200)
    np.testing.assert_array_equal(f.particles, before)
    np.testing.assert_array_equal(f.linear_cov, P)


def test_sharp_likelihood_is_tempered_and_collapse_counted():
    # 1 m noise over the default map's hills, altitude known to 0.5 m: the one-step
    # update would leave a few percent of the particles; progressive correction
    # keeps the ESS up.
    m0 = [5000.0, 3500.0, 1500.0, 50.0, 0.0, 0.0]
    x_true = np.array([5030.0, 3480.0, 1500.2, 50.0, 0.0, 0.0])
    z = float(Altimeter(DefaultTerrain(), 1.0).predict(x_true))
    f = MarginalizedParticleFilter(planar_dynamics(), Altimeter(DefaultTerrain(), 1.0), 2000,
                                   np.random.default_rng(2), FilterOptions())
    f.initialize(m0, np.diag([100.0, 100.0, 0.5, 1.0, 1.0, 0.3]) ** 2)
    info = f.update(z)
    assert info.tempering_stages > 0
    assert info.ess_untempered < 0.1 * 2000 < info.ess_after
    assert f.diagnostics["tempered_updates"] == 1
    assert f.diagnostics["resamples"] == info.tempering_stages + int(info.resampled)
    # plain SIR with a near-exact reading collapses: detected, warned once, counted
    plain = MarginalizedParticleFilter(planar_dynamics(), Altimeter(DefaultTerrain(), 1e-4), 2000,
                                       np.random.default_rng(2), FilterOptions.plain_sir())
    plain.initialize(m0, np.diag([100.0, 100.0, 0.01, 1.0, 1.0, 0.3]) ** 2)
    with pytest.warns(FilterWarning, match="degeneracy"):
        info = plain.update(z)
    assert info.collapse_detected and plain.diagnostics["collapses"] == 1


def test_diagnostics_keys_match_the_particle_filter():
    pf = ParticleFilter(planar_dynamics(), Altimeter(PlanarTerrain(SLOPE, H0), R), 10,
                        np.random.default_rng(0))
    assert set(_mpf().diagnostics) == set(pf.diagnostics)


def test_same_seed_same_result():
    a, b = _mpf(seed=9), _mpf(seed=9)
    for f in (a, b):
        f.update(985.0)
        f.predict(np.ones(3) * 0.1)
        f.update(984.0)
    np.testing.assert_array_equal(a.particles, b.particles)
    np.testing.assert_array_equal(a.linear_cov, b.linear_cov)


# ---------------------------------------------------------------- refusals
class _LiarDynamics(DoubleIntegrator):
    """Claims to be linear but is not x' = F x + B u."""

    def step(self, x, u, noise=None):
        return super().step(x, u, noise) + 1.0


@pytest.mark.parametrize("dyn, match", [
    (DragDoubleIntegrator(DT, acceleration_noise_cov(DT, 0.05)), "not .*is_linear"),
    (_LiarDynamics(DT, acceleration_noise_cov(DT, 0.05)), "differs from F x"),
])
def test_refuses_dynamics_that_are_not_linear(dyn, match):
    with pytest.raises(ParameterError, match=match):
        MarginalizedParticleFilter(dyn, Altimeter(DefaultTerrain(), R), 10, 0)


def test_refuses_other_measurement_models():
    with pytest.raises(ParameterError, match="Altimeter"):
        MarginalizedParticleFilter(planar_dynamics(), object(), 10, 0)


@pytest.mark.parametrize("call, exc", [
    (lambda f: f.update([1.0, 2.0]), ShapeError),
    (lambda f: f.predict(np.zeros(2)), ShapeError),
    (lambda f: f.predict([np.nan, 0, 0]), ShapeError),
    (lambda f: f.planning_set(0, 0), ParameterError),
    (lambda f: f.planning_set(501, 0), ParameterError),
    (lambda f: f.set_particles(np.zeros((3, 5))), ShapeError),
    (lambda f: f.set_particles(np.zeros((3, 6)), [np.nan, 0, 0]), ParameterError),
    (lambda f: f.set_particles(np.zeros((3, 6)), linear_cov=-np.eye(4)), ParameterError),
])
def test_bad_input(call, exc):
    with pytest.raises(exc):
        call(_mpf())


# ---------------------------------------------------------------- NEES, default map
def _detour_controls(T=20):
    t = DT * np.arange(T) + DT / 2
    a2 = 1750.0 * (2 * np.pi / 200.0) ** 2 * np.cos(2 * np.pi * t / 200.0)
    return np.stack([np.zeros(T), a2, np.zeros(T)], axis=1)


def test_nees_consistent_on_default_map():
    # The detour over the hills of the default map (test_filter_consistency.py),
    # 20 seeded runs, N = 2000: the horizontal NEES/2 pooled over the runs at every
    # step within [0.5, 2] (for chi^2_2/2 errors the 20-run mean has sd 0.22).
    P0d = np.diag([300.0, 300.0, 20.0, 2.0, 2.0, 0.5]) ** 2
    m0 = np.array([0.0, 0.0, 1500.0, 50.0, 0.0, 0.0])
    u = _detour_controls()
    dyn = DoubleIntegrator(DT, acceleration_noise_cov(DT, 0.03, "discrete"))
    meas = Altimeter(DefaultTerrain(), 100.0)
    nees = np.empty((20, u.shape[0] + 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for s in range(20):
            rs = np.random.default_rng(s)
            x = m0 + np.linalg.cholesky(P0d) @ rs.standard_normal(6)
            f = MarginalizedParticleFilter(dyn, meas, 2000, np.random.default_rng(s + 1000))
            f.initialize(m0, P0d)
            for k in range(u.shape[0] + 1):
                if k:
                    x = dyn.step(x, u[k - 1], dyn.sample_noise(rs, ()))
                    f.predict(u[k - 1])
                f.update(float(meas.sample(x, rs)))
                e = f.mean()[:2] - x[:2]
                nees[s, k] = e @ np.linalg.solve(f.cov()[:2, :2], e) / 2
    pooled = nees.mean(axis=0)
    assert np.all((pooled >= 0.5) & (pooled <= 2.0)), pooled.round(2)


@pytest.mark.parametrize("ess_threshold", [0.5, 1.0])
def test_mh_move_matches_kalman_filter(ess_threshold):
    # the MH move leaves the posterior invariant: on the plane, the Kalman filter's
    opts = FilterOptions(move="mh", mh_steps=2, ess_threshold=ess_threshold)
    zm, zc = _kalman_comparison(5, options=opts)
    assert zm.max() < MEAN_TOL, zm.max(axis=0)
    assert zc.max() < COV_TOL, zc.max(axis=0)


def test_mh_move_moves_and_counts():
    dyn, u, zs, _ = planar_flight(2, 4)
    f = MarginalizedParticleFilter(dyn, Altimeter(PlanarTerrain(SLOPE, H0), R), 2000,
                                   np.random.default_rng(7),
                                   FilterOptions(move="mh", ess_threshold=1.0))
    f.initialize(M0, P0)
    f.update(zs[0])                       # no past yet: resampled, not moved
    assert "mh_proposed" not in f.diagnostics
    for k in range(1, 5):
        f.predict(u[k - 1])
        f.update(zs[k])
    d = f.diagnostics
    assert d["mh_proposed"] == 4 * 2000
    assert 0.1 * d["mh_proposed"] < d["mh_accepted"] < d["mh_proposed"]
    # the copies of a parent are told apart by the move
    assert np.unique(f.particles[:, 0]).size > 0.5 * 2000
    with pytest.raises(ParameterError, match="move must be"):
        FilterOptions(move="gibbs")
