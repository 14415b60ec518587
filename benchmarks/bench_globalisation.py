"""Benchmark: globalisation of the first solve with the exact-Hessian models (issue 23, item 5).

Run:  python benchmarks/bench_globalisation.py [--seeds 6] [--models exact-abs]

On the first-step instances of ``bench_scp`` (paper size, straight start, the
default map and the seeded hills map, beta 1e-3 and 1e-2) each variant solves
from the straight nominal: the default initial radius (0.5 u_max), the initial
radius u_max, seeded starts (best of three), and a warm-up on the 20 most likely
particles (solve with N_s = 20 first, then from its answer with all N_s). Prints
per map and beta the median / max SCP iterations (summed over the starts or
stages), the largest relative gap to the best cost any variant of the same model
found, and the median process CPU time of a solve.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_scp import first_step_instance, scenario_for  # noqa: E402

from sqp_tan import ParticleOCP  # noqa: E402
from sqp_tan.planning.scp import solve_scp  # noqa: E402
from sqp_tan.planning.trust_region import TrustRegionOptions  # noqa: E402


def warm_up(ocp, u0, model):
    """Solve on the 20 heaviest particles, then on all from that answer."""
    idx = np.argsort(ocp.weights)[::-1][:20]
    w = ocp.weights[idx] / ocp.weights[idx].sum()
    small = ParticleOCP(ocp.costs, ocp.particles[idx], w, ocp.noise[:, idx], ocp.P_l,
                        dynamics=ocp.dynamics, measurement=ocp.measurement, beta=ocp.beta)
    a = solve_scp(small, u0, solver="osqp-raw", fisher_model=model, seeded_starts=False)
    b = solve_scp(ocp, a.u, solver="osqp-raw", fisher_model=model, seeded_starts=False)
    return b.cost, a.nit + b.nit


def variants(model):
    base = dict(solver="osqp-raw", fisher_model=model)
    return {
        "radius 0.5 u_max (default)": lambda o, u: _one(o, u, seeded_starts=False, **base),
        "radius u_max": lambda o, u: _one(o, u, seeded_starts=False,
                                          trust_region=TrustRegionOptions(radius0=o.u_max),
                                          **base),
        "seeded starts (3)": lambda o, u: _one(o, u, seeded_starts=True, **base),
        "N_s = 20 warm-up": lambda o, u: warm_up(o, u, model),
    }


def _one(ocp, u0, **kw):
    r = solve_scp(ocp, u0, **kw)
    return r.cost, sum(r.solver_statuses.values())       # subproblems over all starts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--models", nargs="+", default=["exact-abs"])
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    print(f"load average (1 min) at start: {os.getloadavg()[0]:.2f}")
    print("| model | map | beta | variant | median / max nit | max gap to best | "
          "median CPU ms |")
    print("|---|---|---|---|---|---|---|")
    for map_name in ("default", "hills"):
        sc = scenario_for(map_name)
        for beta in (1e-3, 1e-2):
            ocps = [first_step_instance(sc.replace(beta=beta), seed=s)
                    for s in range(args.seeds)]
            for model in args.models:
                out = {}
                for name, fn in variants(model).items():
                    rows = []
                    for ocp in ocps:
                        u0 = ocp.straight_guidance()
                        t = time.process_time()
                        cost, nit = fn(ocp, u0)
                        rows.append((cost, nit, time.process_time() - t))
                    out[name] = rows
                best = [min(out[n][i][0] for n in out) for i in range(len(ocps))]
                for name, rows in out.items():
                    nit = [r[1] for r in rows]
                    gap = max((r[0] - b) / abs(b) for r, b in zip(rows, best, strict=True))
                    cpu = 1e3 * np.median([r[2] for r in rows])
                    print(f"| {model} | {map_name} | {beta:g} | {name} | {np.median(nit):g} / "
                          f"{max(nit)} | {gap:.1e} | {cpu:.0f} |", flush=True)
    print(f"load average (1 min) at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
