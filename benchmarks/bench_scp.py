"""Benchmark: the Fisher term with its Jacobian, and SCP on P_CF^0 at paper size.

Run:  python benchmarks/bench_scp.py [--repeats 5] [--beta 1e-3 1e-2] [--map default hills]

Instance: the default scenario at paper size (N = 10^4 particles drawn from the
prior, updated on the first measurement Z_0; the N_s = 100 most likely kept,
T = 20), so P_CF^0 is the first solve of a closed-loop flight, started from the
straight nominal. ``--map hills`` flies the same scenario over a second map, a
seeded random hilly DEM (:func:`hills_map`: 60 Gaussian hills and hollows over the
whole 18 x 14 km area on a 50 m grid, read as a ``GridTerrain``), which was not
tuned to anything. Prints a markdown table (one row per instance and model) and,
for ``--models`` of two or more, a per-model summary: iterations, the relative
gap to the best cost any model found on the instance, and the time; numbers go to
docs/performance.md.

``--compare-dir benchmarks/results/compare [--models auto]`` instead re-solves
every recorded instance of the solver comparison (``*/instances.npz``) with the
library's default Fisher model (or the first of ``--models``), cold and with
seeded starts, and with scipy's
SLSQP (analytic gradient, the comparison's own method), against the best cost
recorded in ``compare.csv``.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
import warnings

import numpy as np

from sqp_tan import Altimeter, ParticleOCP, Scenario
from sqp_tan.estimation.fisher import fisher_information
from sqp_tan.planning.options import SCPOptions
from sqp_tan.planning.scp import solve_scp
from sqp_tan.planning.trust_region import TrustRegionOptions
from sqp_tan.world.grid_files import save_terrain_npz


def hills_map(path, seed: int = 7) -> str:
    """Write the second benchmark map: 60 seeded Gaussian hills and hollows (heights
    +-60 m, widths 250-900 m) on a 150 m plain, 50 m grid over x in [-4, 14] km,
    y in [-7, 7] km; returns ``path``."""
    rng = np.random.default_rng(seed)
    x = np.arange(-4000.0, 14001.0, 50.0)
    y = np.arange(-7000.0, 7001.0, 50.0)
    X, Y = np.meshgrid(x, y)
    z = np.full(X.shape, 150.0)
    for _ in range(60):
        cx, cy = rng.uniform(-3000, 13000), rng.uniform(-6000, 6000)
        s, a = rng.uniform(250, 900), rng.uniform(-60, 60)
        z += a * np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * s * s))
    save_terrain_npz(path, x, y, z)
    return str(path)


def scenario_for(map_name: str) -> Scenario:
    """``Scenario.paper()`` on the default map or on :func:`hills_map` (same start
    and target)."""
    sc = Scenario.paper()
    if map_name == "default":
        return sc
    if map_name != "hills":
        raise SystemExit(f"unknown map {map_name!r}: default or hills")
    path = os.path.join(tempfile.gettempdir(), "sqp_tan_bench_hills.npz")
    if not os.path.exists(path):
        hills_map(path)
    return sc.replace(terrain=path, start=(0.0, 0.0), target_xy=(10000.0, 0.0))


def first_step_instance(sc: Scenario, seed: int = 0) -> ParticleOCP:
    """P_CF^0: prior particles weighted by Z_0, the N_s most likely, fixed noise."""
    rng = np.random.default_rng(seed)
    dyn = sc.dynamics_model()
    meas = Altimeter(sc.terrain_model(), sc.R)
    L = np.linalg.cholesky(sc.P0)
    x_true = sc.m0 + L @ rng.standard_normal(6)
    parts = sc.m0 + rng.standard_normal((sc.N, 6)) @ L.T
    z0 = meas.sample(x_true, rng)
    logw = meas.loglik(z0, parts)
    w = np.exp(logw - logw.max())
    w /= w.sum()
    mean = w @ parts
    cov = ((parts - mean).T * w) @ (parts - mean)
    idx = np.argsort(w)[::-1][: sc.Ns]
    ws = w[idx] / w[idx].sum()
    noise = dyn.sample_noise(rng, (sc.T, sc.Ns))
    return ParticleOCP(sc, parts[idx], ws, noise, cov)


def median_time(fn, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--beta", type=float, nargs="+", default=[1e-3, 1e-2])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--solvers", nargs="+", default=["osqp", "osqp-raw", "clarabel"])
    ap.add_argument("--models", nargs="+", default=None,
                    help="Fisher models (default: linear, gauss-newton, hessian; "
                         "hessian and inv-pos for clarabel)")
    ap.add_argument("--no-fisher", action="store_true", help="skip the Fisher timing")
    ap.add_argument("--map", nargs="+", default=["default"], choices=["default", "hills"])
    ap.add_argument("--max-iter", type=int, default=60)
    ap.add_argument("--metric", default="control", choices=["control", "position"],
                    help="the trust region's metric (TrustRegionOptions.metric)")
    ap.add_argument("--compare-dir", default=None,
                    help="re-solve the recorded comparison instances under this folder")
    args = ap.parse_args(argv)
    if args.compare_dir:
        warnings.simplefilter("ignore")
        model = args.models[0] if args.models else SCPOptions().fisher_model
        return compare_instances(args.compare_dir, args.repeats, model)
    warnings.simplefilter("ignore")
    print(f"machine: {platform.machine()}, {platform.python_version()}, "
          f"numpy {np.__version__}")
    sc = Scenario.paper()
    ocp = first_step_instance(sc.replace(beta=1e-3), seed=0)
    u = ocp.straight_guidance()
    for deriv in (() if args.no_fisher else (False, True)):
        t, _ = median_time(lambda d=deriv: fisher_information(
            ocp.dynamics, ocp.measurement, ocp.particles, ocp.weights, ocp.noise, u, ocp.J0,
            ocp.fisher_weights, derivatives=d, check=False), 200)
        print(f"Fisher recursion Ns=100 T=20 {'with' if deriv else 'without'} full Jacobian: "
              f"{t * 1e3:.2f} ms (median of 200)")
    print()
    print("| map | beta | seed | solver | model | nit | cost | time s | linearize ms/it | "
          "cvxpy ms/it | solver ms/it |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    for map_name in args.map:
        msc = scenario_for(map_name)
        for beta in args.beta:
            for seed in range(args.seeds):
                ocp = first_step_instance(msc.replace(beta=beta), seed=seed)
                u0 = ocp.straight_guidance()
                plan = {"osqp": ["linear", "gauss-newton", "hessian"],
                        "osqp-raw": ["linear", "gauss-newton", "hessian"],
                        "clarabel": ["hessian", "inv-pos"]}
                for solver in args.solvers:
                    for model in args.models or plan.get(solver, ["hessian"]):
                        kw = dict(seeded_starts=False,
                                  trust_region=TrustRegionOptions(metric=args.metric))
                        solve_scp(ocp, u0, solver=solver, fisher_model=model, max_iter=2, **kw)
                        t, r = median_time(lambda s=solver, m=model, o=ocp, u0=u0, kw=kw:
                                           solve_scp(o, u0, solver=s, fisher_model=m,
                                                     max_iter=args.max_iter, **kw),
                                           args.repeats)
                        tm = r.timings
                        rows.append((map_name, beta, seed, solver, model, r.nit, r.cost, t,
                                     r.success))
                        print(f"| {map_name} | {beta:g} | {seed} | {solver} | {model} | "
                              f"{r.nit} | {r.cost:.3f} | {t:.3f} | "
                              f"{tm['linearize_s'] / r.nit * 1e3:.2f} | "
                              f"{tm['cvxpy_s'] / r.nit * 1e3:.2f} | "
                              f"{tm['solver_s'] / r.nit * 1e3:.2f} |", flush=True)
    if len({r[3:5] for r in rows}) > 1:
        print_summary(rows)
    return 0


def compare_instances(folder, repeats: int, model: str) -> int:
    """SCP with ``model`` (cold and seeded) and SLSQP on every recorded instance."""
    import csv
    import glob

    from sqp_tan.compare.instances import load_instances
    from sqp_tan.compare.methods import METHODS
    print(f"fisher_model: {model}; SCP runs with "
          f"solver='osqp-raw', max_iter={SCPOptions().max_iter} (the closed loop's); median of "
          f"{repeats} timed calls after a warm-up")
    print()
    print("| instance | best known | SCP model | SCP nit | SCP gap | SCP ms | SCP+seeded gap | "
          "SCP+seeded ms | SLSQP gap | SLSQP ms | SLSQP / SCP |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    slsqp = METHODS["slsqp"].run
    for path in sorted(glob.glob(os.path.join(folder, "*", "instances.npz"))):
        with open(os.path.join(os.path.dirname(path), "compare.csv")) as f:
            best = {r["instance"]: float(r["best_cost"]) for r in csv.DictReader(f)}
        for ocp in load_instances(path):
            u0 = ocp.straight_guidance()
            out = {}
            for key, kw in (("cold", dict(seeded_starts=False)),
                            ("seeded", dict(seeded_starts=True))):
                kw = dict(kw, solver="osqp-raw", max_iter=SCPOptions().max_iter,
                          fisher_model=model)
                solve_scp(ocp, u0, **kw)
                out[key] = median_time(lambda kw=kw, o=ocp, u0=u0: solve_scp(o, u0, **kw),
                                       repeats)
            slsqp(ocp, {"u0": u0, "answers": {}})
            t_sl, sl = median_time(lambda o=ocp, u0=u0: slsqp(o, {"u0": u0, "answers": {}}),
                                   repeats)
            b = min(best[ocp.name], out["cold"][1].cost, out["seeded"][1].cost, sl.cost)
            gap = {k: (v[1].cost - b) / abs(b) for k, v in out.items()}
            t_cold, r = out["cold"]
            print(f"| {ocp.name} | {b:.6f} | {r.fisher_model} | {r.nit} | {gap['cold']:.1e} | "
                  f"{t_cold * 1e3:.0f} | {gap['seeded']:.1e} | {out['seeded'][0] * 1e3:.0f} | "
                  f"{(sl.cost - b) / abs(b):.1e} | {t_sl * 1e3:.0f} | {t_sl / t_cold:.1f}x |",
                  flush=True)
    return 0


def print_summary(rows) -> None:
    """Per map, beta and (solver, model): iterations, the largest relative gap to the
    best cost found on each instance, unconverged solves and the total time."""
    best = {}
    for m, b, s, *_, f, _, _ in rows:
        best[m, b, s] = min(best.get((m, b, s), np.inf), f)
    print()
    print("| map | beta | solver | model | nit per seed | median nit | max gap to best | "
          "unconverged | total time s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for key in dict.fromkeys((r[0], r[1], r[3], r[4]) for r in rows):
        rr = [r for r in rows if (r[0], r[1], r[3], r[4]) == key]
        gap = max((r[6] - best[r[0], r[1], r[2]]) / abs(best[r[0], r[1], r[2]]) for r in rr)
        nit = [r[5] for r in rr]
        print(f"| {key[0]} | {key[1]:g} | {key[2]} | {key[3]} | {', '.join(map(str, nit))} | "
              f"{np.median(nit):g} | {gap:.1e} | {sum(not r[8] for r in rr)} | "
              f"{sum(r[7] for r in rr):.2f} |")


    return 0


if __name__ == "__main__":
    raise SystemExit(main())
