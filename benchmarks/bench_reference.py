"""Estimators against the exact reference on multimodal flights of two maps.

Run from the repository root::

    python benchmarks/bench_reference.py [--runs 20] [--n 10000 2000] [--ref-n 100000]
        [--maps default eggcrate] [--out benchmarks/results/reference.md]

The reference is the unregularised marginalised filter at ``--ref-n`` particles
(:func:`sqp_tan.loop.fixed_flight.reference_estimate`); a second seed of it is
reported as a row of its own (the Monte Carlo floor of the comparison). Maps
and flights (T = 20 steps of 10 s, 7 m altimeter, the default prior: 300 m
standard deviation in position):

* ``default``: :class:`~sqp_tan.world.terrain.DefaultTerrain`, the detour over the
  hills of benchmarks/bench_estimation.py (``hills``), runs 0..runs-1;
* ``eggcrate``: a periodic map made here, ``h = 100 + A(x1) (cos(2 pi x1 / 600)
  + cos(2 pi x2 / 600))`` with ``A(x1) = 25 (1 + 0.3 sin(2 pi x1 / 4000))`` m, flown
  straight east with zero controls. Its period (600 m = 2 prior sd) leaves
  posterior modes on a lattice, weighted by the prior and told apart only by the
  slow modulation of the amplitude: a multimodal posterior by construction.

Candidates (``sqp_tan.estimate`` with ``filter_options``): each estimator with its
default options, with ``bandwidth_scale = 0.5`` and ``0.25`` (a much smaller
global bandwidth), with ``bandwidth = "local"`` (k-nearest-neighbour kernel), and for
the mpf with no jitter (``FilterOptions.reference()``, the reference's options at
a smaller N) and with two Metropolis-Hastings moves per resampling in place of
the jitter (``move = "mh"``). Per map, candidate and N: the pooled horizontal MSE over flights
and steps k >= 10 relative to the reference's; the worst flight's distance of its
mean at k = T from the reference's, in reference posterior sd (Mahalanobis, x1
x2); the horizontal NEES/2 pooled over flights and steps and its worst run's
mean; the pooled squared distance of the mean from the reference's over the
reference's posterior variance ``tr P_xy`` (k >= 10: the bias, in variance units);
the CPU seconds (``time.process_time``) per flight. Every candidate sees the
same truths and readings, and its generator starts from the same seed per run.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir))

from sqp_tan.campaign.scenario import Scenario  # noqa: E402
from sqp_tan.estimation.options import FilterOptions  # noqa: E402
from sqp_tan.loop.fixed_flight import estimate, reference_estimate  # noqa: E402
from sqp_tan.loop.streams import draw_truth, run_streams  # noqa: E402
from sqp_tan.world.measurement import Altimeter  # noqa: E402
from sqp_tan.world.terrain import TERRAINS, Terrain, register_terrain  # noqa: E402

K_MSE = 10
PERIOD = 600.0


class EggCrate(Terrain):
    """The periodic second map (module docstring)."""

    source = "eggcrate(period=600 m, amplitude 25 m x (1 + 0.3 sin(2 pi x1 / 4000)))"

    def _evaluate(self, x, y, order):
        k = 2 * np.pi / PERIOD
        q = 2 * np.pi / 4000.0
        A = 25.0 * (1 + 0.3 * np.sin(q * x))
        Ax = 25.0 * 0.3 * q * np.cos(q * x)
        S = np.cos(k * x) + np.cos(k * y)
        h = 100.0 + A * S
        g = H = None
        if order >= 1:
            g = np.stack([Ax * S - A * k * np.sin(k * x), -A * k * np.sin(k * y)], axis=1)
        if order >= 2:
            Axx = -q * q * (A - 25.0)
            H = np.empty((x.size, 2, 2))
            H[:, 0, 0] = Axx * S - 2 * Ax * k * np.sin(k * x) - A * k * k * np.cos(k * x)
            H[:, 0, 1] = H[:, 1, 0] = -Ax * k * np.sin(k * y)
            H[:, 1, 1] = -A * k * k * np.cos(k * y)
        return h, g, H


if "eggcrate" not in TERRAINS.names():
    register_terrain("eggcrate")(EggCrate)


def detour_controls(T: int, dt: float) -> np.ndarray:
    """benchmarks/bench_estimation.py's detour over the hills."""
    t = dt * np.arange(T) + dt / 2
    a2 = 1750.0 * (2 * np.pi / 200.0) ** 2 * np.cos(2 * np.pi * t / 200.0)
    return np.stack([np.zeros(T), a2, np.zeros(T)], axis=1)


def flights(map_name: str, runs: int, seed: int = 0):
    """Scenario, controls and ``runs`` (truth, readings) of a map's flights
    (``"default-straight"``: the default map flown straight east, over flat land)."""
    terrain = "default" if map_name == "default-straight" else map_name
    sc = Scenario.default(T=20, dt=10.0, R=49.0, terrain=terrain)
    u = (detour_controls(sc.T, sc.dt) if map_name == "default"
         else np.zeros((sc.T, 3)))
    dyn, meas = sc.dynamics_model(), Altimeter(sc.terrain_model(), sc.R)
    out = []
    for r in range(runs):
        t_rng = run_streams(np.random.SeedSequence(seed, spawn_key=(r,)))[0]
        truth = draw_truth(sc, t_rng)
        x = np.empty((sc.T + 1, 6))
        x[0] = truth.x0
        for k in range(sc.T):
            x[k + 1] = dyn.step(x[k], u[k], noise=truth.process_noise[k])
        out.append((x, meas.predict(x) + truth.measurement_noise))
    return sc, u, out


def candidates():
    ref = FilterOptions.reference()
    return [("pf", "pf", None), ("pf", "pf bw x0.25", {"bandwidth_scale": 0.25}),
            ("pf", "pf bw x0.5", {"bandwidth_scale": 0.5}),
            ("pf", "pf local", {"bandwidth": "local"}),
            ("mpf", "mpf", None), ("mpf", "mpf bw x0.25", {"bandwidth_scale": 0.25}),
            ("mpf", "mpf bw x0.5", {"bandwidth_scale": 0.5}),
            ("mpf", "mpf local", {"bandwidth": "local"}), ("mpf", "mpf no jitter", ref),
            ("mpf", "mpf MH", {"move": "mh", "mh_steps": 2})]


def metrics(res, ref, xs):
    e2 = np.array([[np.sum((r.mean[k, :2] - x[k, :2]) ** 2) for k in range(x.shape[0])]
                   for r, x in zip(res, xs, strict=True)])
    nees = np.array([[0.5 * (r.mean[k, :2] - x[k, :2]) @ np.linalg.solve(
        r.cov[k, :2, :2], r.mean[k, :2] - x[k, :2]) for k in range(x.shape[0])]
        for r, x in zip(res, xs, strict=True)])
    dist = [float(np.sqrt((r.mean[-1, :2] - q.mean[-1, :2]) @ np.linalg.solve(
        q.cov[-1, :2, :2], r.mean[-1, :2] - q.mean[-1, :2]))) for r, q in zip(res, ref,
                                                                             strict=True)]
    # bias against the reference: |mean - reference mean|^2 over the reference's
    # posterior variance tr(P_xy), pooled over flights and steps k >= K_MSE
    d2 = np.array([[np.sum((r.mean[k, :2] - q.mean[k, :2]) ** 2) for k in range(K_MSE,
                   x.shape[0])] for r, q, x in zip(res, ref, xs, strict=True)])
    v = np.array([[np.trace(q.cov[k, :2, :2]) for k in range(K_MSE, x.shape[0])]
                  for q, x in zip(ref, xs, strict=True)])
    return (e2[:, K_MSE:].mean(), max(dist), nees.mean(), nees.mean(axis=1).max(),
            d2.sum() / v.sum())


def run(sc, u, fl, est, n, fo, seed_base):
    out, t0 = [], time.process_time()
    for r, (_, z) in enumerate(fl):
        rng = np.random.default_rng([seed_base, r])
        if est == "ref":
            out.append(reference_estimate(sc, u, z[1:], z0=z[0], n_particles=n, rng=rng))
        else:
            out.append(estimate(sc, u, z[1:], z0=z[0], estimator=est, n_particles=n,
                                rng=rng, filter_options=fo))
    return out, (time.process_time() - t0) / len(fl)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--n", type=int, nargs="+", default=[10_000, 2_000])
    ap.add_argument("--ref-n", type=int, default=100_000)
    ap.add_argument("--maps", nargs="+", default=["default", "eggcrate"])
    ap.add_argument("--only", nargs="*", default=None, help="candidate labels to run")
    ap.add_argument("--out", default=None)
    ap.add_argument("--ref-cache", default=None,
                    help="directory keeping the reference's means and covariances")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    lines = ["| map | estimator | N | pooled MSE k>=10 / ref | worst sd at k=T | "
             "sq. distance to ref / ref variance | NEES/2 pooled | worst run NEES/2 | "
             "CPU s per flight |", "|---|---|---|---|---|---|---|---|---|"]
    for m in args.maps:
        sc, u, fl = flights(m, args.runs)
        xs = [x for x, _ in fl]
        cache = (os.path.join(args.ref_cache, f"ref-{m}-{args.runs}-{args.ref_n}.npz")
                 if args.ref_cache else None)
        if cache and os.path.exists(cache):
            with np.load(cache) as f:
                ref = [SimpleNamespace(mean=a, cov=c) for a, c in zip(f["mean"], f["cov"],
                                                                       strict=True)]
                tr = float(f["cpu"])
        else:
            ref, tr = run(sc, u, fl, "ref", args.ref_n, None, 1)
            if cache:
                np.savez(cache, mean=[r.mean for r in ref], cov=[r.cov for r in ref], cpu=tr)
        mse_ref = metrics(ref, ref, xs)[0]
        rows = [("reference, 2nd seed", "ref", args.ref_n, None, 2)]
        rows = [row for row in rows if args.only is None or row[0] in args.only]
        rows += [(lab, est, n, fo, 3) for n in args.n for est, lab, fo in candidates()
                 if args.only is None or lab in args.only]
        lines.append(f"| {m} | reference (unregularised mpf) | {args.ref_n} | 1 (RMSE "
                     f"{np.sqrt(mse_ref):.0f} m) | 0 | 0 | {metrics(ref, ref, xs)[2]:.2f} | "
                     f"{metrics(ref, ref, xs)[3]:.2f} | {tr:.2f} |")
        print(lines[-1], flush=True)
        for lab, est, n, fo, sb in rows:
            res, t = run(sc, u, fl, est, n, fo, sb)
            mse, worst, nees, nees_w, bias = metrics(res, ref, xs)
            lines.append(f"| {m} | {lab} | {n} | {mse / mse_ref:.2f} | {worst:.2f} | "
                         f"{bias:.3f} | {nees:.2f} | {nees_w:.2f} | {t:.2f} |")
            print(lines[-1], flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
