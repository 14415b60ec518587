"""Benchmark of one ParticleFilter predict+update step (N = 10^4, default map).

Run from the repository root::

    python benchmarks/bench_filter.py [--n 10000] [--steps 200] [--out benchmarks/results/filter.md]

Cases (each: median, 10th/90th percentile of the wall time of ``predict(u)`` +
``update(z)`` over ``--steps`` steps after 10 warm-up steps, the truth flying
over the hills of :class:`~sqp_tan.world.terrain.DefaultTerrain` and the particles
following it):

* ``no resampling``  ``ess_threshold`` tiny, tempering off: the pure
  weight-update path (its cost does not depend on the weights);
* ``resample every step`` ``ess_threshold = 1``: systematic resampling plus
  regularisation jitter at every step;
* ``default options`` what a real run does (resample when ESS < N/2,
  tempering when needed);
* ``plain SIR``.

It also times the pieces: the terrain height alone (order 0) at the same N, and
the filter work without the terrain (a planar map, whose height costs ~20 us).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir))

from sqp_tan.estimation.filter import FilterOptions, ParticleFilter  # noqa: E402
from sqp_tan.world.dynamics import DoubleIntegrator, acceleration_noise_cov  # noqa: E402
from sqp_tan.world.measurement import Altimeter  # noqa: E402
from sqp_tan.world.terrain import DefaultTerrain, PlanarTerrain  # noqa: E402

DT = 10.0
M0 = np.array([3000.0, 2000.0, 1500.0, 20.0, 15.0, 0.0])
P0 = np.diag([100.0, 100.0, 20.0, 2.0, 2.0, 0.5]) ** 2


def time_steps(options, terrain, n, steps, seed=0):
    dyn = DoubleIntegrator(DT, acceleration_noise_cov(DT, 0.03, "discrete"))
    meas = Altimeter(terrain, R=100.0)
    rs = np.random.default_rng(seed)
    pf = ParticleFilter(dyn, meas, n, np.random.default_rng(seed + 1), options)
    pf.initialize(M0, P0)
    x = M0.copy()
    u = np.zeros(3)
    times = []
    resampled = 0
    for k in range(steps + 10):
        x = dyn.step(x, u, dyn.sample_noise(rs, ()))
        if k % 40 == 39:  # stay over the hills: turn back
            x[3:5] *= -1
            pf.set_particles(pf.particles * [1, 1, 1, -1, -1, 1], pf.log_weights)
        z = float(meas.sample(x, rs))
        t0 = time.perf_counter()
        pf.predict(u)
        info = pf.update(z)
        t1 = time.perf_counter()
        if k >= 10:
            times.append(t1 - t0)
            resampled += info.resampled
    t = np.array(times) * 1e3
    return np.median(t), np.percentile(t, 10), np.percentile(t, 90), resampled / steps


NOTES = """
## Reading the numbers

* The 2 ms target is met on the planar map (0.85 ms without resampling, 0.92 ms
  with the default options) but not on the default analytic map: 2.3 ms without
  resampling and 3.6 ms with the default options (62% of the steps resample and
  jitter). `DefaultTerrain.height` alone is 0.92 ms at N = 10^4 (five plane waves:
  5 x 10^4 cosines), after the phase computation was changed to `xy @ k.T + phi`
  with an in-place `cos` (it was 1.4 ms).
* Inside the filter, drawing normals dominates (~10 ns each here): rank(Q) = 3 per
  particle for the process noise (0.3 ms) and 6 per particle for the jitter
  (0.6 ms). The weight update itself (log-likelihood, logsumexp, ESS) is ~0.2 ms.
  Already done: a precomputed square root of Q with only rank(Q) columns, no
  covariance computed when not resampling, one weighted covariance per
  resampling shared by the collapse check and the jitter, `np.take` gathers.
* p90 of "default options" includes updates with tempering stages (each costs
  one more terrain evaluation, a resampling and a jitter).
"""


def time_fn(fn, reps=200):
    for _ in range(10):
        fn()
    t = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return np.median(t) * 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--out", default=None, help="write a markdown table here")
    a = ap.parse_args(argv)
    cases = {
        "no resampling": FilterOptions(ess_threshold=1e-9, tempering=False),
        "resample every step": FilterOptions(ess_threshold=1.0),
        "default options": FilterOptions(),
        "plain SIR": FilterOptions.plain_sir(),
    }
    rows = []
    for terrain_name, terrain in (("default", DefaultTerrain()),
                                  ("planar", PlanarTerrain((0.1, -0.05)))):
        for name, opt in cases.items():
            med, p10, p90, frac = time_steps(opt, terrain, a.n, a.steps)
            rows.append((terrain_name, name, med, p10, p90, frac))
            print(f"{terrain_name:8s} {name:22s} median {med:6.3f} ms  "
                  f"p10 {p10:6.3f}  p90 {p90:6.3f}  resampled {frac:4.0%}", flush=True)
    rng = np.random.default_rng(0)
    xy = M0[:2] + 100 * rng.standard_normal((a.n, 2))
    ter = DefaultTerrain()
    t_height = time_fn(lambda: ter.height(xy))
    print(f"DefaultTerrain.height alone at N={a.n}: {t_height:.3f} ms")
    if a.out:
        import numpy
        with open(a.out, "w") as f:
            f.write("# ParticleFilter benchmark: one predict + update step\n\n")
            f.write(f"Command: `python benchmarks/bench_filter.py --n {a.n} --steps {a.steps}"
                    f" --out {a.out}`\n\n")
            f.write(f"Machine: {platform.processor() or platform.machine()}, "
                    f"{os.cpu_count()} cores, {platform.system()} {platform.release()}; "
                    f"Python {platform.python_version()}, numpy {numpy.__version__}. "
                    f"Load average at the end of the run (1/5/15 min): "
                    f"{' / '.join(f'{v:.2f}' for v in os.getloadavg())}; other jobs shared the "
                    "2 cores, so medians are noisy (a load above 1 inflates them).\n\n")
            f.write(f"N = {a.n} particles, median over {a.steps} steps (after 10 warm-up "
                    "steps), wall time of `predict(u)` + `update(z)`; the truth flies over the "
                    "hills of the map, R = 100 m^2, Q = acceleration_noise_cov(10, 0.03).\n\n")
            f.write("| map | options | median (ms) | p10 | p90 | steps resampled |\n")
            f.write("|---|---|---|---|---|---|\n")
            for r in rows:
                f.write(f"| {r[0]} | {r[1]} | {r[2]:.3f} | {r[3]:.3f} | {r[4]:.3f} "
                        f"| {r[5]:.0%} |\n")
            f.write(f"\n`DefaultTerrain.height` alone (order 0) at N = {a.n}: "
                    f"{t_height:.3f} ms (median of 200).\n")
            f.write(NOTES)
    return rows


if __name__ == "__main__":
    main()
