"""Is half Silverman's bandwidth over-confident at small N? NEES on the hill detour.

The hill detour of ``tests/test_mpf.py`` (default map, 7-10 m altimeter, the detour
controls), ``--runs`` seeded flights, each filter at N = 2000 and 10^4 with
``bandwidth_scale`` 1.0 and 0.5: the horizontal NEES/2 pooled over runs and steps,
its largest per-step pooled value, the worst run's mean, and the RMSE_h for k >= 10.

    python benchmarks/bench_bandwidth_nees.py [--runs 40]
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from test_mpf import DT, _detour_controls  # noqa: E402

from sqp_tan.estimation.filter import FilterOptions, ParticleFilter  # noqa: E402
from sqp_tan.estimation.mpf import MarginalizedParticleFilter  # noqa: E402
from sqp_tan.world.dynamics import DoubleIntegrator, acceleration_noise_cov  # noqa: E402
from sqp_tan.world.measurement import Altimeter  # noqa: E402
from sqp_tan.world.terrain import DefaultTerrain  # noqa: E402

P0 = np.diag([300.0, 300.0, 20.0, 2.0, 2.0, 0.5]) ** 2
M0 = np.array([0.0, 0.0, 1500.0, 50.0, 0.0, 0.0])


def flights(cls, n: int, bw: float, runs: int):
    """(NEES/2, squared horizontal error), each (runs, T+1)."""
    u = _detour_controls()
    dyn = DoubleIntegrator(DT, acceleration_noise_cov(DT, 0.03, "discrete"))
    meas = Altimeter(DefaultTerrain(), 100.0)
    nees = np.empty((runs, u.shape[0] + 1))
    sq = np.empty_like(nees)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for s in range(runs):
            rs = np.random.default_rng(s)
            x = M0 + np.linalg.cholesky(P0) @ rs.standard_normal(6)
            f = cls(dyn, meas, n, np.random.default_rng(s + 1000),
                    FilterOptions(bandwidth_scale=bw))
            f.initialize(M0, P0)
            for k in range(u.shape[0] + 1):
                if k:
                    x = dyn.step(x, u[k - 1], dyn.sample_noise(rs, ()))
                    f.predict(u[k - 1])
                f.update(float(meas.sample(x, rs)))
                e = f.mean()[:2] - x[:2]
                nees[s, k] = e @ np.linalg.solve(f.cov()[:2, :2], e) / 2
                sq[s, k] = e @ e
    return nees, sq


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=40)
    args = p.parse_args(argv)
    print("| filter | N | bandwidth_scale | NEES/2 pooled | largest step | worst run | "
          "RMSE_h k>=10 (m) |")
    print("|---|---|---|---|---|---|---|")
    for name, cls in (("mpf", MarginalizedParticleFilter), ("pf", ParticleFilter)):
        for n in (2000, 10_000):
            for bw in (1.0, 0.5):
                nees, sq = flights(cls, n, bw, args.runs)
                print(f"| {name} | {n} | {bw} | {nees.mean():.2f} | {nees.mean(0).max():.2f} | "
                      f"{nees.mean(1).max():.1f} | {np.sqrt(sq[:, 10:].mean()):.0f} |",
                      flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
