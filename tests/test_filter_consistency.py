"""Consistency of the particle filter along fixed flights (NEES, collapse).

Two fixed, known flights, each flown 20 times with seeded truths and noises:

* the default hilly map (:class:`~sqp_tan.world.terrain.DefaultTerrain`), a detour from
  (0, 0) over the hills at (5000, 3500) and back towards (10000, 0), R = 10^2;
* the roughest 10-km east-west strip of the Jacksboro DEM
  (``load_terrain("jacksboro")``, RMS slope 0.40 along the strip), R = 7^2, where
  a filter without collapse prevention occasionally ends with one surviving
  particle.

NEES here is the *horizontal* normalised estimation error squared divided by its
dimension, ``e^T P_xy^{-1} e / 2`` with ``e`` the error of the weighted mean in
(x1, x2) and ``P_xy`` the particle covariance of (x1, x2): its expected value is
1 for a consistent filter (whatever the shape of the posterior).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from sqp_tan.errors import FilterWarning
from sqp_tan.estimation.filter import FilterOptions, ParticleFilter
from sqp_tan.world.dynamics import DoubleIntegrator, acceleration_noise_cov
from sqp_tan.world.measurement import Altimeter
from sqp_tan.world.terrain import DefaultTerrain

DT, T, N, RUNS = 10.0, 20, 2000, 20
P0 = np.diag([300.0, 300.0, 20.0, 2.0, 2.0, 0.5]) ** 2
SIGMA_A = 0.03


def detour_controls() -> np.ndarray:
    """Fixed controls (T, 3): y(t) = 3500 (1 - cos(2 pi t / 200)) / 2 at 50 m/s.

    Piecewise-constant accelerations ``a2 = y''`` at mid-step; the flight reaches
    y ~ 3500 m at x ~ 5000 m (the hills' centre) after 100 s and returns to y ~ 0
    with zero cross-track velocity at (10000, 0).
    """
    t = DT * np.arange(T) + DT / 2
    a2 = 1750.0 * (2 * np.pi / 200.0) ** 2 * np.cos(2 * np.pi * t / 200.0)
    return np.stack([np.zeros(T), a2, np.zeros(T)], axis=1)


def fly(terrain, m0, u, R, options, seed):
    """One seeded run; returns per-step arrays (T+1,) of NEES, ESS, |e|, sigma_h.

    The truth starts at a draw from N(m0, P0) and receives process and measurement
    noise from ``default_rng(seed)``; the filter draws from ``default_rng(seed +
    1000)``. ``sigma_h = sqrt(tr P_xy)`` is the posterior horizontal spread.
    """
    dyn = DoubleIntegrator(DT, acceleration_noise_cov(DT, SIGMA_A, "discrete"))
    meas = Altimeter(terrain, R)
    rs = np.random.default_rng(seed)
    x = m0 + np.linalg.cholesky(P0) @ rs.standard_normal(6)
    pf = ParticleFilter(dyn, meas, N, np.random.default_rng(seed + 1000), options)
    pf.initialize(m0, P0)
    out = np.empty((4, T + 1))
    collapses = 0
    for k in range(T + 1):
        if k:
            x = dyn.step(x, u[k - 1], dyn.sample_noise(rs, ()))
            pf.predict(u[k - 1])
        info = pf.update(float(meas.sample(x, rs)))
        collapses += info.collapse_detected
        e = pf.mean()[:2] - x[:2]
        P = pf.cov()[:2, :2]
        # lstsq: a collapsed (plain SIR) cloud may have a singular P
        out[0, k] = e @ np.linalg.lstsq(P, e, rcond=None)[0] / 2 if np.trace(P) > 0 else np.inf
        out[1, k] = info.ess_after
        out[2, k] = np.linalg.norm(e)
        out[3, k] = np.sqrt(np.trace(P))
    return out, collapses


def campaign(terrain, m0, u, R, options):
    """RUNS seeded runs: arrays (RUNS, T+1) of NEES, ESS, |e|, sigma_h; collapses."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FilterWarning)  # counted, not needed here
        res = [fly(terrain, m0, u, R, options, seed) for seed in range(RUNS)]
    arr = np.array([r[0] for r in res])
    return {"nees": arr[:, 0], "ess": arr[:, 1], "err": arr[:, 2], "sigma": arr[:, 3],
            "collapses": np.array([r[1] for r in res])}


def _summary(name, c):
    pooled = c["nees"].mean(axis=0)
    med = np.median(c["nees"], axis=0)
    return (f"{name}: pooled NEES/step min {pooled.min():.3g} max {pooled.max():.3g}; "
            f"median-of-runs NEES/step min {med.min():.3g} max {med.max():.3g}; "
            f"min ESS {c['ess'].min():.0f}; max |e|/sigma_h {(c['err'] / c['sigma']).max():.3g}; "
            f"runs with a collapse {int((c['collapses'] > 0).sum())}/{RUNS}")


# ------------------------------------------------------------ default map
M0_DEFAULT = np.array([0.0, 0.0, 1500.0, 50.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def default_map_runs():
    ter = DefaultTerrain()
    u = detour_controls()
    return {"regularised": campaign(ter, M0_DEFAULT, u, 100.0, FilterOptions()),
            "plain_sir": campaign(ter, M0_DEFAULT, u, 100.0, FilterOptions.plain_sir())}


def test_detour_flight_goes_over_the_hills():
    dyn = DoubleIntegrator(DT, np.zeros((6, 6)))
    x = M0_DEFAULT.copy()
    traj = [x]
    for uk in detour_controls():
        x = dyn.step(x, uk)
        traj.append(x)
    traj = np.array(traj)
    np.testing.assert_allclose(traj[10, :2], [5000.0, 3500.0], rtol=0, atol=100.0)
    np.testing.assert_allclose(traj[-1, :2], [10000.0, 0.0], rtol=0, atol=100.0)


def test_nees_consistent_on_default_map(default_map_runs):
    c = default_map_runs["regularised"]
    print("\n" + _summary("default map, FilterOptions()", c))
    print(_summary("default map, plain SIR", default_map_runs["plain_sir"]))
    pooled = c["nees"].mean(axis=0)
    # Mean of 20 NEES (target 1) at every one of the 21 steps within [0.5, 2]: for
    # chi^2_2 / 2 errors the 20-run mean has a standard deviation of 0.22, so this is
    # about -2.2 / +4.5 sigma; over 100 runs the pooled mean of this filter is
    # 0.92-1.12 at every step.
    assert np.all((pooled >= 0.5) & (pooled <= 2.0)), pooled.round(2)
    assert c["collapses"].sum() == 0


def test_plain_sir_is_overconfident_on_default_map(default_map_runs):
    # Plain SIR (no collapse prevention) locks onto a wrong velocity over the hills,
    # NEES 10-20+.
    # Robust here (pooled NEES max 100-8000 on each of 5 seed sets of 20 runs), so asserted
    # loosely: beyond the consistent band at some step.
    assert default_map_runs["plain_sir"]["nees"].mean(axis=0).max() > 2.0


# --------------------------------------------------------------- Jacksboro
# Roughest 10 km east-west strip of the map: |grad h| on a 100 m grid, RMS over
# 1 km (N-S) x 10 km (E-W) windows, maximum at centre (12400, 12700), RMS slope 0.40.
M0_JACKSBORO = np.array([7400.0, 12700.0, 1500.0, 50.0, 0.0, 0.0])  # terrain <= 1074 m
ESS_FLOOR = 50          # 2.5 % of N; a collapse has ESS ~ 1
ERR_OVER_SPREAD = 6.0   # |e| <= 6 sigma_h; a collapsed cloud gives 10^2 - 10^3
SPREAD_FLOOR_M = 2.0    # sigma_h >= 2 m; a collapse is "centimetres" (one 7 m-noise
                        # update over slope 0.4 cannot locate to better than ~17 m)


@pytest.fixture(scope="module")
def jacksboro_runs():
    from sqp_tan.world.terrain_io import load_terrain
    ter = load_terrain("jacksboro")
    u = np.zeros((T, 3))  # straight east at 50 m/s: 10 km over the strip
    return campaign(ter, M0_JACKSBORO, u, 49.0, FilterOptions())


def test_jacksboro_flight_is_over_rough_terrain():
    from sqp_tan.world.terrain_io import load_terrain
    ter = load_terrain("jacksboro")
    xs = np.linspace(M0_JACKSBORO[0], M0_JACKSBORO[0] + 50.0 * DT * T, 401)
    g = ter.gradient(np.stack([xs, np.full_like(xs, M0_JACKSBORO[1])], axis=1))
    assert np.sqrt(np.mean(np.sum(g**2, axis=1))) > 0.3


def test_no_collapse_on_rough_jacksboro_terrain(jacksboro_runs):
    c = jacksboro_runs
    print("\n" + _summary("Jacksboro strip, FilterOptions()", c))
    # (1) weights never degenerate: ESS after every update (after its last tempering
    #     stage, before resampling) >= ESS_FLOOR.
    assert c["ess"].min() >= ESS_FLOOR, c["ess"].min(axis=1)
    # (2) the filter's own detector (ESS < 0.5 % N or spread < 1e-3 of the prior
    #     spread) never fired.
    assert c["collapses"].sum() == 0
    # (3) the posterior spread never falls far below the actual error: a collapsed
    #     cloud is confidently wrong.
    np.testing.assert_array_less(c["err"], ERR_OVER_SPREAD * c["sigma"])
    # (4) no centimetre clouds.
    assert c["sigma"].min() >= SPREAD_FLOOR_M
