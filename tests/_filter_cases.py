"""The planar linear-Gaussian case both filter test modules use (a helper, not tests).

On the plane ``h(x1, x2) = SLOPE . (x1, x2) + H0`` the altimeter reading
``z = x3 - h + eta = H_LIN x - H0 + eta`` is linear, so the exact posterior is the
Kalman filter's.
"""

from __future__ import annotations

import numpy as np

from sqp_tan.estimation.filter import FilterOptions
from sqp_tan.estimation.kalman import kalman_filter
from sqp_tan.world.dynamics import DoubleIntegrator, acceleration_noise_cov
from sqp_tan.world.measurement import Altimeter
from sqp_tan.world.terrain import PlanarTerrain

DT = 10.0
SLOPE = (0.1, -0.05)
H0 = 20.0
R = 100.0
M0 = np.array([0.0, 0.0, 1000.0, 50.0, 0.0, 0.0])
P0 = np.diag([100.0, 100.0, 10.0, 1.0, 1.0, 0.3]) ** 2
H_LIN = np.array([-SLOPE[0], -SLOPE[1], 1.0, 0.0, 0.0, 0.0])  # z = H x - h0 + eta


def planar_dynamics(sigma_a=0.05):
    """The double integrator with step ``DT`` and acceleration noise ``sigma_a``."""
    return DoubleIntegrator(DT, acceleration_noise_cov(DT, sigma_a, "discrete"))


def make_filter(cls, n=500, seed=0, options=None, terrain=None, R_=R, dyn=None):
    """A ``cls`` filter (ParticleFilter or MarginalizedParticleFilter) initialised at
    ``N(M0, P0)`` over the planar map (or ``terrain``), seeded by ``seed``."""
    meas = Altimeter(terrain if terrain is not None else PlanarTerrain(SLOPE, H0), R_)
    f = cls(dyn or planar_dynamics(), meas, n, np.random.default_rng(seed),
            options or FilterOptions())
    f.initialize(M0, P0)
    return f


def ideal_ess_fraction(a, r, s=R):
    """ESS / N of importance sampling from a Gaussian prior to the exact posterior.

    Prior predicted measurement ``N(mu, a)``, each particle's likelihood
    ``N(z; ., s)`` (``s = R`` for the particle filter, ``P_33 + R`` for the
    marginalised one), innovation ``r = z - mu``: ``ESS/N = E[L]^2 / E[L^2]`` with
    ``E[L] = N(r; 0, a + s)`` and ``E[L^2] = N(r; 0, a + s/2) / (2 sqrt(pi s))``. It
    comes from the Kalman filter, not from the filter tested, so a wrong filter
    cannot widen its own tolerance.
    """
    el = np.exp(-0.5 * r * r / (a + s)) / np.sqrt(2 * np.pi * (a + s))
    el2 = np.exp(-0.5 * r * r / (a + s / 2)) / np.sqrt(2 * np.pi * (a + s / 2))
    return el * el / (el2 / (2 * np.sqrt(np.pi * s)))


def planar_flight(seed, T):
    """A seeded flight over the plane: ``(dyn, u, zs, kf)``, the controls ``(T, 3)``,
    the readings at k = 0..T and the exact Kalman filter on them."""
    dyn = planar_dynamics()
    rs = np.random.default_rng(seed)
    x = M0 + np.sqrt(np.diag(P0)) * rs.standard_normal(6)
    u = 0.1 * rs.standard_normal((T, 3))
    meas_true = Altimeter(PlanarTerrain(SLOPE, H0), R)
    zs = []
    for k in range(T + 1):
        if k:
            x = dyn.step(x, u[k - 1], dyn.sample_noise(rs, ()))
        zs.append(float(meas_true.sample(x, rs)))
    kf = kalman_filter(dyn.F, dyn.B, dyn.Q, H_LIN, -H0, R, M0, P0, u, np.array(zs))
    return dyn, u, zs, kf


def kalman_predicted(dyn, kf, u, k):
    """The Kalman filter's predicted mean and covariance at step ``k`` (the prior at 0)."""
    if not k:
        return M0, P0
    return (dyn.F @ kf.mean[k - 1] + dyn.B @ u[k - 1],
            dyn.F @ kf.cov[k - 1] @ dyn.F.T + dyn.Q)
