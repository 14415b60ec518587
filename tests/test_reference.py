"""The exact reference: the unregularised marginalised filter through ``sqp_tan.estimate``.

``estimate(..., estimator="mpf", filter_options=FilterOptions.reference())`` (and
:func:`~sqp_tan.loop.fixed_flight.reference_estimate`, the same at N = 10^5 by
default) is the yardstick of docs/results.md. Its only error is Monte Carlo
error, so two seeds must agree; checked here at N = 2·10^4 (seconds) on a flight
of the default map whose posterior is bimodal.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import sqp_tan
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import ParameterError
from sqp_tan.estimation.mpf import MarginalizedParticleFilter
from sqp_tan.estimation.options import FilterOptions
from sqp_tan.loop.fixed_flight import REFERENCE_N, reference_estimate, resolve_filter_options
from sqp_tan.loop.streams import draw_truth, run_streams
from sqp_tan.world.measurement import Altimeter

SC = Scenario.default(T=20, dt=10.0, R=49.0)
#: the run of benchmarks/bench_estimation.py's hill flight whose posterior is bimodal
#: at k = 9 (two modes 1.75 posterior sd apart along the principal axis, an empty gap)
RUN = 4
K_BIMODAL = 9
#: two seeds of the reference at N = 2·10^4 agree within this many posterior sd
SEED_TOLERANCE_SD = 1.5
N_TEST = 20_000


def detour_controls(T, dt):
    """benchmarks/bench_estimation.py's detour over the hills at (5000, 3500)."""
    t = dt * np.arange(T) + dt / 2
    a2 = 1750.0 * (2 * np.pi / 200.0) ** 2 * np.cos(2 * np.pi * t / 200.0)
    return np.stack([np.zeros(T), a2, np.zeros(T)], axis=1)


def flight(run=RUN, seed=0):
    """Controls (T, 3) and readings (T+1,) of run ``run`` along the detour."""
    u = detour_controls(SC.T, SC.dt)
    t_rng = run_streams(np.random.SeedSequence(seed, spawn_key=(run,)))[0]
    truth = draw_truth(SC, t_rng)
    dyn = SC.dynamics_model()
    x = np.empty((SC.T + 1, 6))
    x[0] = truth.x0
    for k in range(SC.T):
        x[k + 1] = dyn.step(x[k], u[k], noise=truth.process_noise[k])
    z = Altimeter(SC.terrain_model(), SC.R).predict(x) + truth.measurement_noise
    return u, z


def sd_distance(a_mean, b_mean, b_cov):
    """Mahalanobis distance of two horizontal positions in ``b``'s posterior sd."""
    e = np.asarray(a_mean)[:2] - np.asarray(b_mean)[:2]
    return float(np.sqrt(e @ np.linalg.solve(np.asarray(b_cov)[:2, :2], e)))


def test_reference_options_are_unregularised():
    o = FilterOptions.reference()
    assert (o.regularize, o.tempering, o.shrinkage, o.jitter_floor) == (False, False, False, 0.0)
    assert REFERENCE_N == 100_000


def test_the_flight_is_bimodal():
    u, z = flight()
    f = MarginalizedParticleFilter(SC.dynamics_model(), Altimeter(SC.terrain_model(), SC.R),
                                   N_TEST, np.random.default_rng(0), FilterOptions.reference())
    f.initialize(np.asarray(SC.m0), np.asarray(SC.P0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        f.update(z[0])
        for k in range(1, K_BIMODAL + 1):
            f.predict(u[k - 1])
            f.update(z[k])
    xy, w = f.particles[:, :2], f.weights
    m = w @ xy
    lam, V = np.linalg.eigh(((xy - m).T * w) @ (xy - m))
    p = (xy - m) @ V[:, -1] / np.sqrt(lam[-1])
    mass, _ = np.histogram(p, bins=np.linspace(-3, 3, 13), weights=w)
    heavy = np.flatnonzero(mass > 0.2)
    # two heavy bins with an (almost) empty bin between them
    assert heavy.size >= 2
    gap = mass[heavy[0] + 1:heavy[-1]]
    assert gap.size and gap.min() < 0.01, mass


def test_two_seeds_of_the_reference_agree_on_a_bimodal_flight():
    u, z = flight()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = sqp_tan.estimate(SC, u, z[1:], z0=z[0], estimator="mpf", n_particles=N_TEST,
                             filter_options=FilterOptions.reference(),
                             rng=np.random.default_rng(11))
        b = reference_estimate(SC, u, z[1:], z0=z[0], n_particles=N_TEST,
                               rng=np.random.default_rng(12))
    assert a.filter_options == b.filter_options == FilterOptions.reference().to_dict()
    assert a.estimator == b.estimator == "mpf"
    for k in (K_BIMODAL, SC.T):
        d = sd_distance(a.mean[k], b.mean[k], b.cov[k])
        assert d < SEED_TOLERANCE_SD, (k, d)


def test_filter_options_mapping_replaces_fields_and_is_validated():
    sc = SC.replace(estimator="mpf")
    assert resolve_filter_options(sc) is sc.filter
    o = resolve_filter_options(sc, {"bandwidth_scale": 0.25, "regularize": True})
    assert o.bandwidth_scale == 0.25 and o.resampling == sc.filter.resampling
    with pytest.raises(ParameterError, match="unknown field"):
        resolve_filter_options(sc, {"bandwith_scale": 0.25})
    with pytest.raises(ParameterError, match="bandwidth_scale"):
        resolve_filter_options(sc, {"bandwidth_scale": -1.0})
    with pytest.raises(ParameterError, match="FilterOptions or a mapping"):
        resolve_filter_options(sc, 0.25)
    u, z = flight()
    res = sqp_tan.estimate(sc, u[:3], z[1:4], n_particles=300, rng=0,
                           filter_options={"regularize": False})
    assert res.filter_options["regularize"] is False


def test_default_filter_options_unchanged():
    u, z = flight()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = sqp_tan.estimate(SC, u[:5], z[1:6], n_particles=500, rng=3)
        b = sqp_tan.estimate(SC, u[:5], z[1:6], n_particles=500, rng=3,
                             filter_options=SC.filter)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert a.filter_options == SC.filter.to_dict()
