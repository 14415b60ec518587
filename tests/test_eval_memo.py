"""The evaluation shortcuts give the same numbers as computing afresh."""

import pickle

import numpy as np
import pytest

from sqp_tan.estimation.fisher import propagate_particles
from sqp_tan.world.dynamics import DoubleIntegrator, acceleration_noise_cov
from sqp_tan.world.measurement import Altimeter
from sqp_tan.world.terrain import DefaultTerrain


def test_altimeter_memo_is_never_stale():
    rng = np.random.default_rng(11)
    meas = Altimeter(DefaultTerrain(), R=100.0)
    x = rng.uniform(0.0, 8000.0, (2000, 6))
    first = meas.predict(x)
    np.testing.assert_array_equal(meas.predict(x.copy()), first)   # served from memory
    first[:] = 0.0                                                # callers may write
    again = meas.predict(x)
    assert np.abs(again).min() > 0.0
    x[5, 0] += 1.0                                                # one moved particle
    moved = meas.predict(x)
    fresh = x[:, 2] - meas.terrain.height(x[:, :2])
    np.testing.assert_array_equal(moved, fresh)
    assert moved[5] != again[5]
    meas.terrain = DefaultTerrain(amplitude=10.0)                 # another map
    np.testing.assert_array_equal(meas.predict(x), x[:, 2] - meas.terrain.height(x[:, :2]))
    assert pickle.loads(pickle.dumps(meas))._last is None


@pytest.mark.parametrize("n", [1, 4, 9])
def test_linear_sensitivities_shared_and_exact(n):
    dyn = DoubleIntegrator(10.0, acceleration_noise_cov(10.0, 0.03))
    rng = np.random.default_rng(n)
    parts = rng.normal(size=(7, 6))
    noise = rng.normal(size=(n, 7, 6))
    _, S1 = propagate_particles(dyn, parts, noise, rng.normal(size=(n, 3)))
    _, S2 = propagate_particles(dyn, parts, noise, rng.normal(size=(n, 3)))
    assert S1 is S2 and not S1.flags.writeable
    # dx[k]/du[j] = F^(k-1-j) B for j < k
    F, B = dyn.F, dyn.B
    for k in range(n + 1):
        for j in range(n):
            want = np.linalg.matrix_power(F, k - 1 - j) @ B if j < k else np.zeros((6, 3))
            np.testing.assert_allclose(S1[k][:, 3 * j:3 * j + 3], want, rtol=1e-14,
                                       atol=1e-14)
