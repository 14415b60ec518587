"""Benchmark of the estimators on fixed flights over the default map.

Run from the repository root::

    python benchmarks/bench_estimation.py [--runs 50] [--n 1000 2000 10000 100000]
        [--R 49] [--estimators pf mpf] [--out benchmarks/results/estimation.md]
    python benchmarks/bench_estimation.py --interleaved 10000 --runs 10

Two fixed flights over :class:`~sqp_tan.world.terrain.DefaultTerrain` (the default
scenario: start (0, 0), 50 m/s east, T = 20 steps of 10 s, prior standard
deviations 300 m / 20 m / 2 m/s, acceleration noise 0.03 m/s^2, altimeter
noise ``sqrt(R)``, 7 m by default):

* ``straight``: zero controls, along y = 0 over the flat land;
* ``hills``: the open-loop detour of tests/test_filter_consistency.py, over the
  hills at (5000, 3500) and back to (10000, 0).

Each flight has ``--runs`` true trajectories (initial state, process and
altimeter noise from the closed loop's truth stream of run ``r``,
:func:`sqp_tan.loop.closed_loop.run_streams`); every estimator and every ``N`` sees
the same truths and readings, and its generator starts from the same seed
(common random numbers). Each run is estimated with :func:`sqp_tan.estimate`.

Reported per flight, estimator and ``N``: the horizontal RMSE over the runs,
``RMSE_k = sqrt(mean_r |e_rk|^2)``, averaged over the steps k = 0..T, at the
final step, and over the hills (the steps whose noise-free position has a
terrain slope above 0.05); the median over runs and steps of ``|e_rk|``; the
horizontal NEES/2 ``e^T P_xy^{-1} e / 2`` pooled over runs and steps and the
worst run's mean; the mean wall time per step (predict + update, ms). The
largest ``N`` is the converged yardstick: each RMSE is also given as a ratio to
the mean of the estimators' RMSEs at the largest ``N``. The PCRB (horizontal,
``sqrt(tr (J_k^{-1})_xy)``) is computed on 4000 true trajectories.

``--interleaved N`` only times the estimators at ``N`` particles on the hill
flight, alternating them run by run so that the machine's load hits them alike.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir))

from sqp_tan.campaign.scenario import Scenario  # noqa: E402
from sqp_tan.estimation.pcrb import PCRBTracker  # noqa: E402
from sqp_tan.loop.fixed_flight import estimate  # noqa: E402
from sqp_tan.loop.streams import draw_truth, run_streams  # noqa: E402
from sqp_tan.world.measurement import Altimeter  # noqa: E402

HILL_SLOPE = 0.05


def detour_controls(T: int, dt: float) -> np.ndarray:
    """y(t) = 3500 (1 - cos(2 pi t / 200)) / 2 at 50 m/s (tests/test_filter_consistency.py)."""
    t = dt * np.arange(T) + dt / 2
    a2 = 1750.0 * (2 * np.pi / 200.0) ** 2 * np.cos(2 * np.pi * t / 200.0)
    return np.stack([np.zeros(T), a2, np.zeros(T)], axis=1)


def simulate(sc, u, r, seed):
    """Truth (T+1, 6) and readings (T+1,) of run ``r`` along the controls ``u``."""
    t_rng, f_seed_rng, _ = run_streams(np.random.SeedSequence(seed, spawn_key=(r,)))
    truth = draw_truth(sc, t_rng)
    dyn = sc.dynamics_model()
    meas = Altimeter(sc.terrain_model(), sc.R)
    x = np.empty((sc.T + 1, 6))
    x[0] = truth.x0
    for k in range(sc.T):
        x[k + 1] = dyn.step(x[k], u[k], noise=truth.process_noise[k])
    z = meas.predict(x) + truth.measurement_noise
    return x, z


def filter_seed(r, seed):
    """The filter stream's seed of run ``r`` (a fresh generator per estimator and N)."""
    return np.random.SeedSequence(seed, spawn_key=(r,)).spawn(3)[1]


def pcrb(sc, u, n_truths=4000, seed=12345):
    """Horizontal PCRB ``sqrt(tr (J_k^-1)_xy)``, k = 0..T, over sampled true trajectories."""
    rng = np.random.default_rng(seed)
    dyn = sc.dynamics_model()
    meas = Altimeter(sc.terrain_model(), sc.R)
    x = sc.m0 + rng.standard_normal((n_truths, 6)) @ np.linalg.cholesky(sc.P0).T
    w = np.full(n_truths, 1.0 / n_truths)
    tr = PCRBTracker(dyn, meas, sc.P0)
    out = [tr.initialize(x, w)]
    for k in range(sc.T):
        x_new = dyn.step(x, u[k], noise=dyn.sample_noise(rng, n_truths))
        out.append(tr.step(u[k], x, w, x_new, w))
        x = x_new
    J = np.array(out)
    return np.sqrt(np.trace(np.linalg.inv(J)[:, :2, :2], axis1=1, axis2=2))


def metrics(err, nees, hills):
    rmse = np.sqrt(np.mean(err ** 2, axis=0))
    return {"avg": rmse.mean(), "final": rmse[-1],
            "hills": rmse[hills].mean() if hills.any() else np.nan,
            "median": float(np.median(err)), "nees": float(nees.mean()),
            "nees_worst": float(nees.mean(axis=1).max())}


def run_flight(sc, u, runs, ns, names, seed):
    truths = [simulate(sc, u, r, seed) for r in range(runs)]
    out = {}
    for name in names:
        for n in ns:
            err = np.empty((runs, sc.T + 1))
            nees = np.empty((runs, sc.T + 1))
            ms = np.empty(runs)
            t0 = time.perf_counter()
            for r, (x, z) in enumerate(truths):
                res = estimate(sc, u, z[1:], z0=z[0], estimator=name, n_particles=n,
                               rng=np.random.default_rng(filter_seed(r, seed)))
                e = res.mean[:, :2] - x[:, :2]
                err[r] = np.linalg.norm(e, axis=1)
                nees[r] = np.einsum("ki,ki->k", e, np.linalg.solve(
                    res.cov[:, :2, :2], e[:, :, None])[:, :, 0]) / 2
                ms[r] = 1e3 * res.step_time[1:].mean()
            out[(name, n)] = {"err": err, "nees": nees, "ms": float(ms.mean())}
            print(f"  {name:>4} N={n:>6}: {time.perf_counter() - t0:6.1f} s", flush=True)
    return out


def table(flight, sc, u, res, ns, names, bound):
    dyn = sc.dynamics_model()
    x = [np.asarray(sc.m0, float)]
    for k in range(sc.T):
        x.append(dyn.step(x[-1], u[k]))
    g = sc.terrain_model().gradient(np.array(x)[:, :2])
    hills = np.linalg.norm(g, axis=1) > HILL_SLOPE
    top = max(ns)
    conv = {key: np.mean([metrics(res[(nm, top)]["err"], res[(nm, top)]["nees"], hills)[key]
                          for nm in names]) for key in ("avg", "final", "hills")}
    pc = {"avg": bound.mean(), "final": bound[-1],
          "hills": bound[hills].mean() if hills.any() else np.nan}
    lines = [f"### {flight} flight ({int(hills.sum())} of {sc.T + 1} steps over the hills)",
             "",
             "| estimator | N | RMSE avg (m) | / conv | RMSE final | / conv | RMSE hills "
             "| / conv | median err | NEES/2 pooled | NEES/2 worst run | ms/step |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name in names:
        for n in ns:
            m = metrics(res[(name, n)]["err"], res[(name, n)]["nees"], hills)
            ratio = {k: m[k] / conv[k] if np.isfinite(conv[k]) else np.nan for k in conv}
            lines.append(
                f"| {name} | {n} | {m['avg']:.1f} | {ratio['avg']:.3f} | {m['final']:.1f} | "
                f"{ratio['final']:.3f} | {m['hills']:.1f} | {ratio['hills']:.3f} | "
                f"{m['median']:.1f} | {m['nees']:.2f} | {m['nees_worst']:.1f} | "
                f"{res[(name, n)]['ms']:.2f} |")
    lines.append(f"| converged (mean at N={top}) | | {conv['avg']:.1f} | | {conv['final']:.1f} "
                 f"| | {conv['hills']:.1f} | | | | | |")
    lines.append(f"| PCRB | | {pc['avg']:.1f} | | {pc['final']:.1f} | | {pc['hills']:.1f} "
                 "| | | | | |")
    return "\n".join(lines)


def interleaved_timing(sc, u, n, runs, names, seed):
    """Median ms/step of each estimator at ``n``, the estimators alternating run by run
    (so that a change in the machine's load hits them alike)."""
    times = {name: [] for name in names}
    for r in range(runs):
        x, z = simulate(sc, u, r, seed)
        order = names if r % 2 == 0 else names[::-1]
        for name in order:
            res = estimate(sc, u, z[1:], z0=z[0], estimator=name, n_particles=n,
                           rng=np.random.default_rng(filter_seed(r, seed)))
            times[name].extend(1e3 * res.step_time[1:])
    lines = [f"### ms per step at N = {n}, hills flight, {runs} runs, estimators interleaved",
             "", "| estimator | median | p10 | p90 | mean |", "|---|---:|---:|---:|---:|"]
    for name, t in times.items():
        t = np.array(t)
        lines.append(f"| {name} | {np.median(t):.2f} | {np.percentile(t, 10):.2f} | "
                     f"{np.percentile(t, 90):.2f} | {t.mean():.2f} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--n", type=int, nargs="+", default=[1000, 2000, 10_000, 100_000])
    ap.add_argument("--R", type=float, default=49.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--estimators", nargs="+", default=["pf", "mpf"])
    ap.add_argument("--flights", nargs="+", default=["straight", "hills"])
    ap.add_argument("--out", default=None)
    ap.add_argument("--interleaved", type=int, metavar="N", default=None,
                    help="only time the estimators at N particles, interleaved run by run")
    args = ap.parse_args(argv)
    sc = Scenario.default(R=args.R)
    if args.interleaved:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            text = interleaved_timing(sc, detour_controls(sc.T, sc.dt), args.interleaved,
                                      args.runs, args.estimators, args.seed)
        print(text)
        if args.out:
            with open(args.out, "w") as f:
                f.write(text + "\n")
        return
    ns = sorted(args.n)
    flights = {"straight": np.zeros((sc.T, 3)), "hills": detour_controls(sc.T, sc.dt)}
    parts = [f"Estimation benchmark: {args.runs} runs per flight, R = {args.R:g} m^2, "
             f"seed {args.seed}; {platform.processor() or platform.machine()}, "
             f"Python {platform.python_version()}, NumPy {np.__version__}", ""]
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # filter warnings are counted, not needed here
        for flight in args.flights:
            u = flights[flight]
            print(f"{flight} flight", flush=True)
            res = run_flight(sc, u, args.runs, ns, args.estimators, args.seed)
            parts += [table(flight, sc, u, res, ns, args.estimators, pcrb(sc, u)), ""]
            print(parts[-2], flush=True)
    parts.append(f"total wall time {time.perf_counter() - t0:.0f} s")
    text = "\n".join(parts)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
