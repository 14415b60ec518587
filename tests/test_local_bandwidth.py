"""The local (k-nearest-neighbour) regularisation kernel, ``FilterOptions(bandwidth="local")``.

On a two-mode cloud over flat ground (the reading carries no information, every
update resamples) the global kernel's jitter spans the gap between the modes
and the local one's does not; both keep each mode's mean.
"""

from __future__ import annotations

import numpy as np
import pytest

from sqp_tan.errors import ParameterError
from sqp_tan.estimation.filter import ParticleFilter
from sqp_tan.estimation.mpf import MarginalizedParticleFilter
from sqp_tan.estimation.options import FilterOptions
from sqp_tan.world.dynamics import DoubleIntegrator, acceleration_noise_cov
from sqp_tan.world.measurement import Altimeter
from sqp_tan.world.terrain import PlanarTerrain

N = 2000
SEP = 1000.0  # the modes sit at x1 = +-SEP, 20 m wide


def two_modes(seed):
    rng = np.random.default_rng(seed)
    x = np.empty((N, 6))
    x[:, 0] = np.where(np.arange(N) < N // 2, -SEP, SEP) + 20.0 * rng.standard_normal(N)
    x[:, 1] = 20.0 * rng.standard_normal(N)
    x[:, 2] = 1500.0 + 5.0 * rng.standard_normal(N)
    x[:, 3:] = [50.0, 0.0, 0.0] + 0.5 * rng.standard_normal((N, 3))
    return x


def jittered(cls, bandwidth, seed=0):
    dyn = DoubleIntegrator(10.0, acceleration_noise_cov(10.0, 0.03))
    meas = Altimeter(PlanarTerrain((0.0, 0.0), 100.0), 49.0)
    opts = FilterOptions(ess_threshold=1.0, tempering=False, bandwidth=bandwidth)
    f = cls(dyn, meas, N, np.random.default_rng(seed), opts)
    f.set_particles(two_modes(seed))
    info = f.update(1400.0)
    assert info.resampled
    return f.particles


@pytest.mark.parametrize("cls", [ParticleFilter, MarginalizedParticleFilter])
def test_local_kernel_keeps_the_modes_apart(cls):
    in_gap = {b: int(np.sum(np.abs(jittered(cls, b)[:, 0]) < SEP / 2))
              for b in ("global", "local")}
    assert in_gap["global"] > N // 50, in_gap   # the global kernel bridges the gap
    assert in_gap["local"] == 0, in_gap


@pytest.mark.parametrize("cls", [ParticleFilter, MarginalizedParticleFilter])
def test_local_kernel_keeps_each_modes_mean_and_spread(cls):
    x = jittered(cls, "local", seed=3)
    for side in (-1, 1):
        mode = x[np.sign(x[:, 0]) == side]
        assert abs(mode.shape[0] - N / 2) < 0.1 * N
        assert abs(mode[:, 0].mean() - side * SEP) < 5.0
        assert 15.0 < mode[:, 0].std() < 30.0        # 20 m, inflated by at most 1 + h^2
        assert abs(mode[:, 2].mean() - 1500.0) < 2.0


def test_bandwidth_options_are_validated():
    assert FilterOptions().bandwidth == "global"
    with pytest.raises(ParameterError, match="bandwidth must be"):
        FilterOptions(bandwidth="knn")
    with pytest.raises(ParameterError, match="local_k"):
        FilterOptions(local_k=1)
    with pytest.raises(ParameterError, match="local_k"):
        FilterOptions(local_k=2.5)
