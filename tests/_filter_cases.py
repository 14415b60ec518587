"""The planar linear-Gaussian case both filter test modules use (a helper, not tests).

On the plane ``h(x1, x2) = SLOPE . (x1, x2) + H0`` the altimeter reading
``z = x3 - h + eta = H_LIN x - H0 + eta`` is linear, so the exact posterior is the
Kalman filter's.
"""

from __future__ import annotations

import numpy as np

from sqp_tan.dynamics import DoubleIntegrator, acceleration_noise_cov
from sqp_tan.filter import FilterOptions
from sqp_tan.measurement import Altimeter
from sqp_tan.terrain import PlanarTerrain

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
