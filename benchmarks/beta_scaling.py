"""Does one scaling rule for beta carry across maps? The normalisers of the beta study.

For each map of ``benchmarks/beta_study.py`` (the paper scenario on the default map,
the seeded hills map and Jacksboro at R = 49) this builds the first-step problem
``P_CF^0`` of ``--instances`` seeded worlds and evaluates, at straight guidance
(the ``beta = 0`` optimum):

* ``C`` = control + terminal cost (what the Fisher term competes with);
* ``Phi`` = the Fisher term per unit beta, ``sum_k 1 / tr(J_k)`` (m^2);
* ``Phi0`` = the same with the prior's information only, ``m / tr(J_0)``;
* ``I`` = the terrain's information per step, ``E[|grad h|^2] / R`` over the planning set.

A rule "beta = c / X" carries across maps if the best beta of each map (from the
study's paired campaigns) times ``X`` is about the same number on every map.

    python benchmarks/beta_scaling.py OUT [--instances 10]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from bench_scp import first_step_instance  # noqa: E402
from beta_study import scenarios  # noqa: E402


def normalisers(sc, instances: int) -> dict[str, float]:
    """Median over seeded first steps of C, Phi, Phi0 and I (see the module docstring)."""
    rows = []
    terrain = sc.terrain_model()
    for seed in range(instances):
        ocp = first_step_instance(sc.replace(beta=1.0), seed=seed)
        u = ocp.straight_guidance()
        ev = ocp.evaluate(u, derivatives=False)
        m = ocp.fisher_steps
        tr0 = float(np.sum(np.diag(ocp.J0) * np.asarray(ocp.fisher_weights)))
        g = terrain.gradient(ocp.particles[:, :2]) if hasattr(terrain, "gradient") else None
        info = float(np.mean(np.sum(np.asarray(g) ** 2, axis=-1)) / sc.R) \
            if g is not None else float("nan")
        rows.append((ev.control + ev.terminal, ev.fisher, m / tr0, info))
    return dict(zip(("C", "Phi", "Phi0", "I"), np.median(np.array(rows), axis=0),
                    strict=True))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path, help="folder for the hills map file")
    p.add_argument("--instances", type=int, default=10)
    p.add_argument("--best", nargs=3, type=float, default=None,
                   metavar=("DEFAULT", "HILLS", "JACKSBORO"),
                   help="each map's best beta, to print beta * X per candidate rule")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    scs = scenarios(args.out, runs=args.instances)
    print("| map | C | Phi (m^2) | Phi0 (m^2) | I | Phi / C | Phi0 / C | beta * Phi / C |")
    print("|---|---|---|---|---|---|---|---|")
    for j, (name, sc) in enumerate(scs.items()):
        n = normalisers(sc, args.instances)
        best = args.best[j] if args.best else float("nan")
        print(f"| {name} | {n['C']:.4g} | {n['Phi']:.4g} | {n['Phi0']:.4g} | {n['I']:.3g} | "
              f"{n['Phi'] / n['C']:.3g} | {n['Phi0'] / n['C']:.3g} | "
              f"{best * n['Phi'] / n['C']:.3g} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
